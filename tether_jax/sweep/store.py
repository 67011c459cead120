"""The results store of a sweep: a folder of Parquet parts plus a JSON manifest.

Layout (a standard Parquet dataset: `pyarrow.parquet.read_table(folder)`, pandas and
polars read it directly, since files starting with "_" or "." are skipped):

    OUT/_manifest.json        format, spec (+ hash), versions, and the committed parts
    OUT/part-000000.parquet   one row per sample; schema metadata: the spec (JSON), its
    OUT/part-000001.parquet   hash and the package version
    OUT/_lock                 flock()ed while a sweep writes (released by the kernel on
                              kill -9)

Commit protocol of a chunk: write `.tmp-part-NNNNNN.parquet.<pid>`, fsync, rename it to
`part-NNNNNN.parquet` (atomic), fsync the folder, then rewrite the manifest the same
way (temp file + fsync + rename).  A reader trusts the manifest only, so a partially
written chunk is never read back as complete; a crash between the two renames leaves a
complete part that is not yet listed, which the next writer adopts after checking its
spec hash and that its samples are new (no chunk redone, none lost, none duplicated).
Leftover temp files are deleted when a writer opens the store.

Checksums: the manifest records each part's size and SHA-256.  A writer opening the
store checks every listed part once; a damaged one (missing, wrong size, wrong SHA-256)
is moved aside to `_damaged/part-NNNNNN.parquet.<UTC time>` (renamed, never deleted) and
dropped from the manifest, with one line on stderr, so its samples are to do again and
the sweep recomputes them; the good parts are not touched.  A reader (`read`, `verify`)
checks the bytes it reads and refuses a damaged store with one line naming the parts.
"""

from __future__ import annotations

import datetime
import errno
import hashlib
import json
import os
import re
import sys
from pathlib import Path

import numpy as np

from ..io import TMP_PREFIX, fsync_dir, write_bytes_atomic
from ..solve import STEP_COLUMNS, SUMMARY_UNITS, Status
from ..version import __version__
from ._spec import SweepSpec

FORMAT = "tether_jax.sweep/1"
MANIFEST = "_manifest.json"
LOCK = "_lock"
DAMAGED = "_damaged"  # damaged parts moved aside by a writer (never deleted)
_PART = re.compile(r"^part-(\d{6,})\.parquet$")
META_PREFIX = "tether_jax.sweep."


class StoreError(ValueError):
    """The output path cannot hold this sweep (another sweep, not a store, damaged, busy)."""


def _versions() -> dict:
    import jax
    import pyarrow

    return {
        "tether_jax": __version__,
        "jax": jax.__version__,
        "numpy": np.__version__,
        "pyarrow": pyarrow.__version__,
    }


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _check_part(folder: Path, part: dict) -> tuple[bytes | None, str | None]:
    """(the bytes of a listed part, None) when its file matches its manifest entry (size
    and SHA-256), else (None, what is wrong)."""
    try:
        data = (folder / part["file"]).read_bytes()
    except FileNotFoundError:
        return None, "is missing"
    except OSError as e:
        return None, f"cannot be read ({e.strerror or e})"
    if len(data) != part["bytes"]:
        return None, f"has {len(data):,} bytes, {MANIFEST} says {part['bytes']:,}"
    if hashlib.sha256(data).hexdigest() != part["sha256"]:
        return None, "fails its SHA-256 checksum"
    return data, None


def _damaged_message(path: Path, problems: list[str]) -> str:
    """One line: the damaged parts (the first five) and how to repair the store."""
    shown = "; ".join(problems[:5]) + (
        f"; and {len(problems) - 5} more" if len(problems) > 5 else ""
    )
    return (
        f"{path}: damaged store: {shown}; re-run the same 'tether-jax sweep' command "
        f"(with --out {path}) to move the damaged part(s) aside and compute their "
        f"samples again"
    )


def _stamp() -> str:
    """UTC time for the name of a part moved aside, e.g. 20250101T120000Z."""
    return datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")


def _aside_path(folder: Path, name: str, stamp: str) -> Path:
    """A free path `folder/_damaged/<name>.<stamp>[.k]` for a damaged part."""
    base = folder / DAMAGED / f"{name}.{stamp}"
    target, k = base, 0
    while target.exists():
        k += 1
        target = base.with_name(f"{base.name}.{k}")
    return target


def _blocking_file(path: Path) -> Path | None:
    """The nearest existing ancestor of `path` that is not a folder, if any."""
    for p in [path, *path.parents]:
        if p.exists():
            return None if p.is_dir() else p
    return None


def _cannot_create(path: Path, e: OSError) -> StoreError:
    blocker = _blocking_file(path)
    why = f"{blocker} is not a folder" if blocker is not None else (e.strerror or str(e))
    return StoreError(
        f"{path}: cannot create the output folder ({why}); choose another output path"
    )


def _runs(samples: np.ndarray) -> list[list[int]]:
    """Sorted sample indices as [start, stop) runs."""
    s = np.sort(np.asarray(samples, dtype=np.int64))
    if not len(s):
        return []
    breaks = np.nonzero(np.diff(s) != 1)[0]
    starts = np.concatenate([[s[0]], s[breaks + 1]])
    stops = np.concatenate([s[breaks] + 1, [s[-1] + 1]])
    return [[int(a), int(b)] for a, b in zip(starts, stops, strict=True)]


def _from_runs(runs) -> np.ndarray:
    if not runs:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([np.arange(a, b, dtype=np.int64) for a, b in runs])


def _diff(a, b, prefix="") -> list[str]:
    """Paths where two JSON-like values differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in list(a) + [k for k in b if k not in a]:
            p = f"{prefix}.{k}" if prefix else str(k)
            if k not in a or k not in b:
                out.append(p)
            else:
                out += _diff(a[k], b[k], p)
        if not out and list(a) != list(b):
            out.append(f"{prefix or 'spec'} (order)")
        return out
    return [] if a == b else [prefix or "spec"]


def _schema(columns: dict):
    import pyarrow as pa

    types = {
        "sample": pa.int64(),
        "status": pa.int32(),
        "status_name": pa.string(),
        "slack": pa.bool_(),
        "error": pa.string(),
    }
    fields = []
    for k, v in columns.items():
        if k in types:
            t = types[k]
        elif np.asarray(v).dtype.kind in "iu":
            t = pa.int64()
        else:
            t = pa.float64()
        fields.append(pa.field(k, t))
    return pa.schema(fields)


def _units(columns: dict) -> dict[str, str]:
    """The unit of every summary and step-count column present (`SUMMARY_UNITS`)."""
    units = {k: u for k, u in SUMMARY_UNITS.items() if k in columns}
    units.update({k: "-" for k in STEP_COLUMNS if k in columns})
    return units


def to_table(columns: dict, spec=None):
    """A chunk's columns as a `pyarrow.Table`, with the sweep metadata in its schema.

    Args:
        columns: {name: column}, as returned by `sweep.run_chunk`.
        spec: the `SweepSpec`, or None.

    Returns:
        The table; its schema metadata (keys prefixed `META_PREFIX`) holds the format, the
        versions and the units of the summary and step-count columns, and with a `spec`
        also the spec (JSON), its hash and the dispersed fields (`inputs`).
    """
    import pyarrow as pa

    schema = _schema(columns)
    arrays = [
        pa.array(list(columns[f.name]) if f.type == pa.string() else columns[f.name], type=f.type)
        for f in schema
    ]
    meta = {
        f"{META_PREFIX}format": FORMAT,
        f"{META_PREFIX}versions": json.dumps(_versions()),
        f"{META_PREFIX}units": json.dumps(_units(columns)),
    }
    if spec is not None:
        meta[f"{META_PREFIX}spec"] = json.dumps(spec.to_dict())
        meta[f"{META_PREFIX}spec_hash"] = spec.spec_hash
        meta[f"{META_PREFIX}inputs"] = json.dumps(list(spec.dispersions))
    return pa.Table.from_arrays(arrays, schema=schema.with_metadata(meta))


def table_metadata(table) -> dict:
    """The sweep metadata of a table or Parquet schema.

    Args:
        table: a `pyarrow.Table` or `pyarrow.Schema`.

    Returns:
        {name: value} of the metadata keys prefixed `META_PREFIX` (prefix removed); spec,
        versions, units and inputs decoded from JSON, the others as strings.
    """
    import pyarrow as pa

    schema = table if isinstance(table, pa.Schema) else table.schema
    raw = {k.decode(): v.decode() for k, v in (schema.metadata or {}).items()}
    out = {}
    for k, v in raw.items():
        if k.startswith(META_PREFIX):
            name = k[len(META_PREFIX) :]
            out[name] = json.loads(v) if name in ("spec", "versions", "units", "inputs") else v
    return out


class SweepStore:
    """A sweep's results folder.

    Writers use `create_or_resume` (exclusive, validates and recovers); readers use `open`
    and `read` (manifest-listed parts only).  A store is a context manager that releases a
    writer's lock on exit (`close`).

    Attributes:
        path: the store's folder.
        manifest: the manifest (a dict, as in `_manifest.json`).
        repaired: the damaged parts this writer moved aside (their samples to recompute).
    """

    def __init__(self, path: Path, manifest: dict, lock=None):
        self.path = Path(path)
        self.manifest = manifest
        self._lock = lock
        self.repaired: list[str] = []  # parts moved aside by this writer (to recompute)

    # ---- opening ---------------------------------------------------------------------
    @classmethod
    def open(cls, path) -> SweepStore:
        """Open an existing store for reading.

        Args:
            path: the store's folder.

        Returns:
            The `SweepStore` (read-only: no lock).

        Raises:
            StoreError: `path` is not a folder, has no manifest, or its manifest is
                damaged or of another format.
        """
        path = Path(path)
        if not path.is_dir():
            raise StoreError(f"{path}: no such sweep store (not a folder)")
        return cls(path, _load_manifest(path))

    @classmethod
    def create_or_resume(cls, path, spec) -> SweepStore:
        """Open `path` for writing `spec`: create it or resume it.

        A missing or empty folder is created; a store of the same sweep is resumed (temp
        files deleted, damaged parts moved aside, complete unlisted parts adopted).

        Args:
            path: the store's folder.
            spec: the `SweepSpec` to write.

        Returns:
            The `SweepStore`, holding the store's lock.

        Raises:
            StoreError: changing nothing, when the path is a file, a non-empty folder that
                is not a store, a store of a different sweep, a damaged store, or one
                being written by another process (or cannot be created or written).
        """
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise StoreError(f"{path}: exists and is not a folder; choose another output path")
        manifest_path = path / MANIFEST
        if path.is_dir() and not manifest_path.exists():
            visible = [
                p.name
                for p in path.iterdir()
                if not p.name.startswith(TMP_PREFIX) and p.name != LOCK
            ]
            if visible:
                raise StoreError(
                    f"{path}: exists, is not empty and is not a sweep store (no "
                    f"{MANIFEST}); choose another output path"
                )
        manifest = _load_manifest(path) if manifest_path.exists() else None
        if manifest is not None:
            _check_same_sweep(path, manifest, spec)
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise _cannot_create(path, e) from None
        lock = _take_lock(path)
        try:
            if manifest is None:
                manifest = {
                    "format": FORMAT,
                    "spec_hash": spec.spec_hash,
                    "identity": spec.identity(),
                    "spec": spec.to_dict(),
                    "versions": _versions(),
                    "created": _now(),
                    "updated": _now(),
                    "samples": spec.samples,
                    "parts": [],
                }
                try:
                    write_bytes_atomic(manifest_path, _dump(manifest))
                except OSError as e:
                    raise StoreError(
                        f"{path}: cannot write {MANIFEST} ({e.strerror or e}); "
                        f"choose another output path"
                    ) from None
            store = cls(path, manifest, lock)
            store._recover(spec)
            if spec.samples != manifest.get("samples") or spec.to_dict() != manifest["spec"]:
                manifest.update(
                    samples=max(spec.samples, manifest.get("samples", 0)),
                    spec=spec.to_dict(),
                    updated=_now(),
                )
                store._write_manifest()
            return store
        except BaseException:
            _release(lock)
            raise

    def close(self) -> None:
        """Release the writer's lock (nothing for a reader)."""
        _release(self._lock)
        self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- state -----------------------------------------------------------------------
    @property
    def parts(self) -> list[dict]:
        """The manifest's entries of the committed parts (file, rows, bytes, sha256,
        samples as [start, stop) runs, invalid)."""
        return self.manifest["parts"]

    @property
    def n_rows(self) -> int:
        """The rows (samples) in the committed parts."""
        return int(sum(p["rows"] for p in self.parts))

    def invalid_rows(self) -> int:
        """The rows with status INVALID_INPUT.

        Counted per part in the manifest; read from the part's status column for a part
        listed without the count.
        """
        return int(sum(self._invalid_of(p) for p in self.parts))

    def _invalid_of(self, part: dict) -> int:
        if "invalid" in part:
            return int(part["invalid"])
        import pyarrow.parquet as pq

        status = pq.read_table(self.path / part["file"], columns=["status"]).column("status")
        return _count_invalid(status.to_numpy())

    def done_samples(self) -> np.ndarray:
        """The sorted indices (int64) of the samples in committed parts."""
        if not self.parts:
            return np.zeros(0, dtype=np.int64)
        return np.sort(np.concatenate([_from_runs(p["samples"]) for p in self.parts]))

    @property
    def spec(self):
        """The manifest's spec as a `SweepSpec`."""
        return SweepSpec.from_dict(self.manifest["spec"], source=str(self.path / MANIFEST))

    # ---- writing ---------------------------------------------------------------------
    def commit(self, columns: dict, spec) -> str:
        """Write one chunk atomically and list it in the manifest.

        Args:
            columns: the chunk's columns, as returned by `sweep.run_chunk`.
            spec: the `SweepSpec` (written to the part's metadata).

        Returns:
            The part's file name.

        Raises:
            StoreError: the store is opened read-only, or the chunk repeats samples
                (within itself or already in the store).
        """
        import pyarrow.parquet as pq

        if self._lock is None:
            raise StoreError(f"{self.path}: store opened read-only")
        samples = np.asarray(columns["sample"], dtype=np.int64)
        if len(np.unique(samples)) != len(samples) or np.isin(samples, self.done_samples()).any():
            raise StoreError(f"{self.path}: chunk repeats samples already in the store")
        name = f"part-{self._next_seq():06d}.parquet"
        final = self.path / name
        tmp = self.path / f"{TMP_PREFIX}{name}.{os.getpid()}"
        table = to_table(columns, spec)
        with open(tmp, "wb") as f:
            pq.write_table(table, f)
            f.flush()
            os.fsync(f.fileno())
        digest, size = _sha256(tmp), tmp.stat().st_size
        os.replace(tmp, final)
        fsync_dir(self.path)
        self.parts.append(
            {
                "file": name,
                "rows": len(samples),
                "bytes": size,
                "sha256": digest,
                "samples": _runs(samples),
                "invalid": _count_invalid(columns["status"]),
            }
        )
        self.manifest["updated"] = _now()
        self._write_manifest()
        return name

    def _write_manifest(self) -> None:
        write_bytes_atomic(self.path / MANIFEST, _dump(self.manifest))

    def _next_seq(self) -> int:
        seqs = [int(m.group(1)) for p in self.path.iterdir() if (m := _PART.match(p.name))]
        seqs += [int(_PART.match(p["file"]).group(1)) for p in self.parts]
        return max(seqs, default=-1) + 1

    def _recover(self, spec) -> None:
        """Delete temp files; move damaged listed parts aside (`_drop_damaged`); adopt
        complete, unlisted parts of this sweep (a crash between part rename and manifest
        write)."""
        import pyarrow.parquet as pq

        for p in self.path.iterdir():
            if p.name.startswith(TMP_PREFIX):
                p.unlink(missing_ok=True)
        self._drop_damaged()
        listed = {p["file"]: p for p in self.parts}
        done = self.done_samples()
        adopted = False
        for f in sorted(self.path.iterdir()):
            if not _PART.match(f.name) or f.name in listed:
                continue
            try:
                pf = pq.ParquetFile(f)
                meta = table_metadata(pf.schema_arrow)
                cols = pf.read(columns=["sample", "status"])
                samples = cols.column("sample").to_numpy()
            except Exception as e:  # noqa: BLE001 - any unreadable file is reported
                raise StoreError(
                    f"{self.path}: unlisted, unreadable part {f.name} ({e}); move it away to resume"
                ) from None
            if meta.get("spec_hash") != spec.spec_hash:
                raise StoreError(
                    f"{self.path}: unlisted part {f.name} belongs to another "
                    f"sweep; move it away to resume"
                )
            if np.isin(samples, done).any() or len(np.unique(samples)) != len(samples):
                raise StoreError(
                    f"{self.path}: unlisted part {f.name} repeats samples "
                    f"already in the store; move it away to resume"
                )
            self.parts.append(
                {
                    "file": f.name,
                    "rows": len(samples),
                    "bytes": f.stat().st_size,
                    "sha256": _sha256(f),
                    "samples": _runs(samples),
                    "invalid": _count_invalid(cols.column("status").to_numpy()),
                }
            )
            done = np.concatenate([done, samples])
            adopted = True
        if adopted:
            self.parts.sort(key=lambda p: p["file"])
            self._write_manifest()

    def _drop_damaged(self) -> None:
        """Check every listed part (size and SHA-256, once); move each damaged one aside to
        `_damaged/` (a rename: nothing is deleted), then drop them from the manifest, so
        their samples are to do again; one line on stderr per part.  A crash between the
        renames and the manifest write leaves listed parts that are missing, which the
        next writer drops the same way; the good parts are never touched."""
        damaged = [(p, why) for p in self.parts if (why := _check_part(self.path, p)[1])]
        if not damaged:
            return
        stamp, lines = _stamp(), []
        for part, why in damaged:
            samples = _from_runs(part["samples"])
            todo = (
                f"its {len(samples)} sample(s) {samples.min()}..{samples.max()}"
                if len(samples)
                else "it holds no samples"
            )
            if (self.path / part["file"]).exists():
                where = f"moved to {self._move_aside(part['file'], stamp)}"
            else:
                where = f"dropped from {MANIFEST}"
            lines.append(
                f"tether-jax: warning: {self.path}: damaged part {part['file']} "
                f"({why}) {where}; {todo} are to be computed again"
            )
        gone = {id(p) for p, _ in damaged}
        self.manifest["parts"] = [p for p in self.parts if id(p) not in gone]
        self.manifest["updated"] = _now()
        self._write_manifest()
        self.repaired += [p["file"] for p, _ in damaged]
        for line in lines:
            print(line, file=sys.stderr)

    def _move_aside(self, name: str, stamp: str) -> str:
        """Rename the part `name` to `_damaged/<name>.<stamp>` (fsynced); the new path,
        relative to the store."""
        target = _aside_path(self.path, name, stamp)
        try:
            target.parent.mkdir(exist_ok=True)
            os.replace(self.path / name, target)
        except OSError as e:
            raise StoreError(
                f"{self.path}: damaged part {name} cannot be moved aside to "
                f"{DAMAGED}/ ({e.strerror or e}); move it away to resume"
            ) from None
        fsync_dir(target.parent)
        fsync_dir(self.path)
        return str(target.relative_to(self.path))

    # ---- reading ---------------------------------------------------------------------
    def read(self, columns=None):
        """All committed rows as one `pyarrow.Table`, sorted by sample.

        Each part's bytes are checked against the manifest (size, SHA-256) as they are read.

        Args:
            columns: the columns to read (None: all).

        Returns:
            The table, with the manifest's spec, spec hash and versions in its schema
            metadata.

        Raises:
            StoreError: a damaged store (naming every damaged part, or a part that cannot
                be decoded, or duplicate samples), or a store that holds no results yet.
        """
        import pyarrow as pa

        tables, problems = [], []
        for p in self.parts:
            data, why = _check_part(self.path, p)
            if why is not None:
                problems.append(f"{p['file']} {why}")
            elif not problems:
                tables.append(_parse_part(self.path, p["file"], data, columns))
        if problems:
            raise StoreError(_damaged_message(self.path, problems))
        if not tables:
            raise StoreError(f"{self.path}: the store holds no results yet")
        table = pa.concat_tables(tables, promote_options="default")
        if "sample" in table.column_names:
            s = table.column("sample").to_numpy()
            if len(np.unique(s)) != len(s):
                raise StoreError(f"{self.path}: damaged store: duplicate samples")
            table = table.take(np.argsort(s, kind="stable"))
        meta = dict(table.schema.metadata or {})
        meta[f"{META_PREFIX}spec".encode()] = json.dumps(self.manifest["spec"]).encode()
        meta[f"{META_PREFIX}spec_hash".encode()] = self.manifest["spec_hash"].encode()
        meta[f"{META_PREFIX}versions".encode()] = json.dumps(self.manifest["versions"]).encode()
        return table.replace_schema_metadata(meta)

    def verify(self) -> None:
        """Check every listed part against its recorded size and SHA-256.

        Raises:
            StoreError: naming every damaged part.
        """
        problems = [
            f"{p['file']} {why}"
            for p in self.parts
            if (why := _check_part(self.path, p)[1]) is not None
        ]
        if problems:
            raise StoreError(_damaged_message(self.path, problems))


def _count_invalid(status) -> int:
    return int(np.sum(np.asarray(status) == Status.INVALID_INPUT))


def _parse_part(folder: Path, name: str, data: bytes, columns=None):
    """The Parquet bytes of a part (already checked) as a table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_table(pa.BufferReader(data), columns=columns)
    except (OSError, ValueError, pa.ArrowException) as e:
        raise StoreError(f"{folder}: damaged store: {name} cannot be decoded ({e})") from None


def read_results(path):
    """The results of a sweep store folder (or a single Parquet file).

    Args:
        path: a store's folder, or a Parquet file.

    Returns:
        A `pyarrow.Table` (a store's: see `SweepStore.read`).

    Raises:
        StoreError: the file cannot be read, or the folder is not a readable store.
    """
    import pyarrow.parquet as pq

    path = Path(path)
    if path.is_file():
        try:
            return pq.read_table(path)
        except (OSError, ValueError) as e:  # pyarrow's errors are OSError/ValueError
            raise StoreError(f"{path}: cannot read this Parquet file ({e})") from None
    return SweepStore.open(path).read()


def _dump(manifest: dict) -> bytes:
    return (json.dumps(manifest, indent=1, allow_nan=False) + "\n").encode()


def _load_manifest(path: Path) -> dict:
    f = path / MANIFEST
    try:
        m = json.loads(f.read_text())
    except FileNotFoundError:
        raise StoreError(f"{path}: not a sweep store (no {MANIFEST})") from None
    except (OSError, ValueError) as e:
        raise StoreError(f"{path}: damaged store: cannot read {MANIFEST} ({e})") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise StoreError(
            f"{path}: not a {FORMAT} store (format {m.get('format')!r})"
            if isinstance(m, dict)
            else f"{path}: damaged {MANIFEST}"
        )
    return m


def _check_same_sweep(path: Path, manifest: dict, spec) -> None:
    if manifest.get("spec_hash") == spec.spec_hash:
        return
    diffs = _diff(manifest.get("identity", {}), spec.identity())
    shown = ", ".join(diffs[:6]) + (", ..." if len(diffs) > 6 else "")
    raise StoreError(
        f"{path}: holds a different sweep (differs in: {shown or 'spec'}); "
        f"choose another output path or delete it"
    )


def _take_lock(path: Path):
    import fcntl

    try:
        fd = os.open(path / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise StoreError(
            f"{path}: cannot write in this folder ({e.strerror or e}); choose another output path"
        ) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        os.close(fd)
        if e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            raise StoreError(f"{path}: another process is writing this sweep store") from None
        raise StoreError(f"{path}: cannot lock {LOCK} ({e.strerror or e})") from None
    return fd


def _release(fd) -> None:
    if fd is None:
        return
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
