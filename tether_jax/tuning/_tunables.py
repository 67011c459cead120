"""What is tuned: sweep field paths of gains, switch-on length and schedule parameters, with
normalized coordinates (value = initial + scale * x)."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import GAIN_NAMES, AbstractSchedule
from ..sweep import resolve_field, set_traced

GAIN_TERMS = ("const", "per_nu", "per_inv_eta")


GAIN_FIELDS = tuple(f"gains.{g}.{t}" for g in GAIN_NAMES for t in GAIN_TERMS) + (
    "gains.K_c",
    "gains.L_T",
)


# a tuned field that moves another with it when the two are equal in the preset
TIES = {"schedule.L1": ("control.L_on",)}


_TUNABLE_ROOTS = ("gains.", "control.", "schedule.")


def schedule_fields(schedule) -> tuple[str, ...]:
    """The field paths of a schedule's own tunable parameters, as it declares them.

    Args:
        schedule: the scenario's schedule.

    Returns:
        `AbstractSchedule.tunable_fields` prefixed with "schedule.", e.g.
        ("schedule.c_tilde",).

    Raises:
        ValueError: the schedule is not an `AbstractSchedule`.
    """
    if not isinstance(schedule, AbstractSchedule):
        raise ValueError(
            f"a {type(schedule).__name__} schedule declares no tunable_fields: subclass "
            f"tether_jax.schedules.AbstractSchedule"
        )
    return tuple(f"schedule.{f}" for f in type(schedule).tunable_fields)


class Tunables(eqx.Module):
    """The tuned fields (sweep field paths, SI) and their normalized coordinates x.

    value = initial + scale * x (scale = |initial|, at least 1 for gain terms).  Build
    with `tunables`.

    Attributes:
        names: the tuned field paths (static).
        targets: a `sweep.Target` per name (static).
        tied: per name, the tuple of tied Targets: the fields that take the same value
            (static).
        initial: (n,) the initial values (SI).
        scales: (n,) the scales of the coordinates (SI).
    """

    names: tuple[str, ...] = eqx.field(static=True)
    targets: tuple = eqx.field(static=True)  # sweep.Target per name
    tied: tuple = eqx.field(static=True)  # per name: tuple of tied Targets
    initial: jax.Array
    scales: jax.Array

    @property
    def size(self) -> int:
        """n, the number of tuned fields."""
        return len(self.names)

    def values(self, x):
        """The field values at normalized coordinates.

        Args:
            x: (n,) coordinates.

        Returns:
            (n,) values, initial + scales * x (SI).
        """
        return self.initial + self.scales * x

    def coordinates(self, values):
        """The normalized coordinates of field values (the inverse of `values`).

        Args:
            values: (n,) values (SI).

        Returns:
            (n,) coordinates.
        """
        return (jnp.asarray(values) - self.initial) / self.scales

    def apply(self, values, inputs):
        """Set every tuned (and tied) field.

        Args:
            values: (n,) values (SI).
            inputs: (params, scenario).

        Returns:
            (params, scenario) with the fields set.
        """
        targets, vals = [], []
        for i, (t, tied) in enumerate(zip(self.targets, self.tied, strict=True)):
            for target in (t, *tied):
                targets.append(target)
                vals.append(values[i])
        return set_traced(targets, vals, inputs)

    def as_dict(self, values) -> dict[str, float]:
        """The values by field path, including tied fields.

        Args:
            values: (n,) values (SI).

        Returns:
            {field: value} (JSON-ready floats).
        """
        v = np.asarray(values, dtype=np.float64)
        out = {}
        for i, (t, tied) in enumerate(zip(self.targets, self.tied, strict=True)):
            for target in (t, *tied):
                out[target.path] = float(v[i])
        return out


def tunables(base, fields: Sequence[str] | None = None, *, schedule: bool = False) -> Tunables:
    """The `Tunables` over a (params, scenario) base.

    A field in `TIES` whose tied field has the same value in `base` (and is not tuned
    itself) moves it too.

    Args:
        base: (params, scenario), e.g. `sweep.base_inputs(spec)`.
        fields: sweep field paths under gains., control. or schedule. (default:
            `GAIN_FIELDS`, the three terms of the seven gains, K_c and L_T).
        schedule: add the schedule's own parameters (`schedule_fields`: what the
            schedule declares, e.g. c~, L1, L2, the Eq. 17 gains).

    Returns:
        The `Tunables`, with the values of `base` as initial values.

    Raises:
        ValueError: no fields, a field listed twice, a field outside gains., control.,
            schedule., a field that starts at 0 with no scale floor, or (from
            `schedule_fields`) a schedule that declares no tunable fields; errors of
            `sweep.resolve_field` for an unknown path.
    """

    names = list(GAIN_FIELDS if fields is None else fields)
    if schedule:
        names += [f for f in schedule_fields(base[1].schedule) if f not in names]
    if not names:
        raise ValueError("tunables: no fields to tune")
    if len(set(names)) != len(names):
        raise ValueError(f"tunables: a field is listed twice in {names}")
    targets, tied, init, scales = [], [], [], []
    for name in names:
        if not name.startswith(_TUNABLE_ROOTS):
            raise ValueError(
                f"cannot tune {name!r}: tunable fields start with {', '.join(_TUNABLE_ROOTS)}"
            )
        t = resolve_field(name, base)
        v0 = float(t.get(base))
        ties = []
        for other in TIES.get(name, ()):
            o = resolve_field(other, base)
            if float(o.get(base)) == v0 and other not in names:
                ties.append(o)
        floor = 1.0 if name.startswith("gains.K") else 0.0
        scale = max(abs(v0), floor)
        if scale == 0.0:
            raise ValueError(f"cannot tune {name!r} from 0 (no scale); give it a value")
        targets.append(t)
        tied.append(tuple(ties))
        init.append(v0)
        scales.append(scale)
    return Tunables(
        tuple(names),
        tuple(targets),
        tuple(tied),
        jnp.asarray(init, dtype=jnp.float64),
        jnp.asarray(scales, dtype=jnp.float64),
    )
