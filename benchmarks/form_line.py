"""Why FORM's line search stops on a margin: the smooth margin along the HL-RF step from
each start's last point, against its linear prediction, and central differences of it
against the reverse-mode directional derivative.

    python benchmarks/form_line.py LABEL SPEC [VALUES] [--rtol R --atol A] [--part line|fd|both]
        [--form PATH]

LABEL names a finished analysis in out/reliability/LABEL (its form.json, or --form);
SPEC and VALUES are the spec and the `--values` file that analysis was run with.  For
every start, at its last accepted point u with the smooth margin g and gradient grad g,
the HL-RF step d (`tether_jax.reliability._form.hlrf_direction`) is evaluated at
u + lam d, lam = 0, 1/64, ..., 1, beside the linear prediction g + lam grad g . d and
the exact (hard) margin of the forward runs ("line").  At start 0's point, the smooth
margin at lam = +-1e-4, +-1e-3, +-4e-3 gives central differences to compare with
grad g . d ("fd"), at the gradient solve's tolerances (default the analysis's: rtol
1e-5, atol 1e-7) or tighter ones.  A margin whose values do not follow its gradient over
the steps HL-RF takes stops the merit line search: this says whether the gradient or the
margin is at fault.  Writes benchmarks/results/form_line_LABEL.json
(form_line_LABEL_rtolR.json at other tolerances), with the machine and the versions.
Slow: a batch of 8 Fig. 4 gradients takes 1-4 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result  # noqa: E402

from tether_jax.cli._args import read_values  # noqa: E402
from tether_jax.reliability._analysis import ReliabilitySettings, _with_values  # noqa: E402
from tether_jax.reliability._form import FormSettings, hlrf_direction  # noqa: E402
from tether_jax.reliability._margin import exact_margins, margin_and_gradient  # noqa: E402
from tether_jax.reliability._space import standard_space  # noqa: E402
from tether_jax.sweep import load_spec  # noqa: E402
from tether_jax.tuning import GradConfig  # noqa: E402

LINE = (0.0, 1 / 64, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)
FD = (1e-4, 1e-3, 4e-3)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("label")
    ap.add_argument("spec")
    ap.add_argument("values", nargs="?")
    ap.add_argument("--rtol", type=float, default=1e-5)
    ap.add_argument("--atol", type=float, default=1e-7)
    ap.add_argument("--part", choices=("line", "fd", "both"), default="both")
    ap.add_argument("--form", help="the form.json (default out/reliability/LABEL/form.json)")
    a = ap.parse_args()
    spec = _with_values(load_spec(a.spec), read_values(a.values, "--values") if a.values else None)
    st = ReliabilitySettings(config=GradConfig(rtol=a.rtol, atol=a.atol, slack_event=False))
    space = standard_space(spec)
    floor = float(st.objective.tension_floor)
    form_path = Path(a.form) if a.form else Path("out/reliability") / a.label / "form.json"
    form = json.loads(form_path.read_text())["form"]
    rows = len(LINE)
    fn = margin_and_gradient(space, st.objective, st.config, grad_rows=rows)

    def at(u):  # g, grad g and the HL-RF step at u (the batch padded to `rows`)
        g, gr = (np.asarray(x) for x in fn(np.repeat(u[None], rows, 0)))
        return g[0], gr[0], hlrf_direction(u[None], g[:1], gr[:1], FormSettings().max_step)[0]

    out = {"label": a.label, "form": str(form_path), "rtol": a.rtol, "atol": a.atol}
    out |= {"line": [], "fd": None}
    if a.part in ("line", "both"):
        lam = np.asarray(LINE)
        for i, s in enumerate(form["starts"]):
            t = time.perf_counter()
            u = np.asarray(s["u"])
            g, gr, d = at(u)
            pts = u[None] + lam[:, None] * d[None]
            gl, _ = (np.asarray(x) for x in fn(pts))
            ge = exact_margins(space, pts, floor, rows=rows)["margin"]
            rec = {
                "start": i,
                "u_norm": float(np.linalg.norm(u)),
                "grad_norm": float(np.linalg.norm(gr)),
                "step_norm": float(np.linalg.norm(d)),
                "lam": lam.tolist(),
                "smooth_N": gl.tolist(),
                "linear_N": (g + lam * (gr @ d)).tolist(),
                "exact_N": np.asarray(ge).tolist(),
                "seconds": round(time.perf_counter() - t, 1),
            }
            print(json.dumps(rec), flush=True)
            out["line"].append(rec)
    if a.part in ("fd", "both"):
        t = time.perf_counter()
        u = np.asarray(form["starts"][0]["u"])
        g, gr, d = at(u)
        lam = np.array([0.0] + [s * h for h in FD for s in (-1, 1)] + [1e-2])
        gl, grl = (np.asarray(x) for x in fn(u[None] + lam[:, None] * d[None]))
        out["fd"] = {
            "start": 0,
            "lam": lam.tolist(),
            "smooth_N": gl.tolist(),
            "reverse_mode_N_per_step": float(gr @ d),
            "reverse_mode_along_N_per_step": [float(x @ d) for x in grl],
            "central_N_per_step": {
                f"{h:g}": float((gl[2 * k + 2] - gl[2 * k + 1]) / (2 * h)) for k, h in enumerate(FD)
            },
            "seconds": round(time.perf_counter() - t, 1),
        }
        print(json.dumps(out["fd"]), flush=True)
    tol = "" if (a.rtol, a.atol) == (1e-5, 1e-7) else f"_rtol{a.rtol:g}"
    write_result(f"form_line_{a.label}{tol}", {"machine": machine_info(), **out})


if __name__ == "__main__":
    main()
