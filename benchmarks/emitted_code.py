"""How fast the fused A1-A8 residual loop runs against what the core could do, read from
the machine code XLA emits for it.

    python benchmarks/emitted_code.py [--batch 256]

Compiles the vmapped residual (one evaluation per member, as `profile_step.py`'s
`residual` stage) with XLA's dump switched on, disassembles every kernel object file of
the program (`objdump -d`), and counts per kernel: instructions, packed (vector) and
scalar double-precision arithmetic, calls (transcendentals go through libm-like calls),
and the loop over the batch.  Beside it: the measured time per member (in-loop, as
`profile_step.py`), XLA's flop count, and the core's FP64 peak from its vector width
(AVX2/AVX-512 flags of /proc/cpuinfo, two FMA pipes, the clock of /proc/cpuinfo).
Results: benchmarks/results/emitted_code_jax-<version>.json.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result  # noqa: E402

PACKED = re.compile(r"\bv?(add|sub|mul|div|fmadd\w*|fmsub\w*|fnmadd\w*|fnmsub\w*|sqrt|max|min)pd\b")
SCALAR = re.compile(r"\bv?(add|sub|mul|div|fmadd\w*|fmsub\w*|fnmadd\w*|fnmsub\w*|sqrt|max|min)sd\b")


def cpu_peak_gflops() -> dict:
    flags, mhz = set(), None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
            if line.startswith("cpu MHz") and mhz is None:
                mhz = float(line.split(":", 1)[1])
    except OSError:
        pass
    width = 8 if "avx512f" in flags else 4 if "avx2" in flags else 2
    fma = 2 if "fma" in flags else 1
    ghz = (mhz or 2000.0) / 1e3
    return {
        "doubles_per_vector": width,
        "fma": "fma" in flags,
        "clock_ghz": ghz,
        # two vector pipes, an FMA = 2 flops
        "fp64_peak_gflops_per_core": 2 * width * fma * ghz,
        "scalar_fma_gflops_per_core": 2 * fma * ghz,
    }


def disassemble(obj: Path) -> dict:
    text = subprocess.run(
        ["objdump", "-d", "--no-show-raw-insn", str(obj)], capture_output=True, text=True
    ).stdout
    insns = [
        ln.split("\t", 1)[1].strip()
        for ln in text.splitlines()
        if re.match(r"^\s+[0-9a-f]+:\t", ln)
    ]
    mnem = Counter(i.split()[0] for i in insns if i)
    packed = sum(1 for i in insns if PACKED.search(i.split()[0] if i else ""))
    scalar = sum(1 for i in insns if SCALAR.search(i.split()[0] if i else ""))
    ymm = sum(1 for i in insns if "ymm" in i or "zmm" in i)
    return {
        "kernel": obj.name.split("obj-file.", 1)[-1].removesuffix(".o"),
        "instructions": len(insns),
        "packed_fp64_arith": packed,
        "scalar_fp64_arith": scalar,
        "wide_register_insns": ymm,
        "calls": mnem.get("call", 0) + mnem.get("callq", 0),
        "jumps": sum(v for k, v in mnem.items() if k.startswith("j")),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=256)
    args = ap.parse_args(argv)
    dump = Path(tempfile.mkdtemp(prefix="tether_jax_dump_"))
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_dump_to={dump} --xla_dump_hlo_as_text"
    ).strip()
    os.environ["TETHER_JAX_CACHE_DIR"] = "off"  # a cached program is not re-emitted
    import jax
    import profile_step as ps

    stages = ps.member_stages("fig4", args.batch)
    f, th, y = stages["residual"]
    compiled = ps.timed_loop(f, th, y)
    sec, _ = ps.loop_seconds(compiled, th, y, 5)
    f0, th0, y0 = stages["empty"]
    base, _ = ps.loop_seconds(ps.timed_loop(f0, th0, y0), th0, y0, 5)
    ns = 1e9 * max(sec - base, 0.0) / args.batch
    cost = ps.cost(compiled, args.batch)
    objs = sorted(dump.glob("*.o"))
    # the kernels of the timed-loop program: its module is the newest dumped with a loop
    mods = sorted({o.name.split(".obj-file.")[0] for o in objs if ".jit_run." in o.name})
    kernels = [disassemble(o) for o in objs if mods and o.name.startswith(mods[-1])]
    peak = cpu_peak_gflops()
    flops = cost.get("flops_per_member", float("nan"))
    gflops = flops / ns if ns else float("nan")
    result = {
        "benchmark": "emitted_code",
        "description": __doc__.strip().splitlines()[0],
        "batch": args.batch,
        "ns_per_member": ns,
        "xla_flops_per_member": flops,
        "achieved_gflops": gflops,
        "cpu": peak,
        "fraction_of_vector_peak": gflops / peak["fp64_peak_gflops_per_core"],
        "cycles_per_member": ns * peak["clock_ghz"],
        "kernels": kernels,
        "machine": machine_info(),
    }
    print(
        f"residual at batch {args.batch}: {ns:.0f} ns/member, {flops:.0f} flops "
        f"-> {gflops:.2f} GFLOP/s ({100 * result['fraction_of_vector_peak']:.1f} % of the "
        f"{peak['fp64_peak_gflops_per_core']:.0f} GFLOP/s FP64 vector peak of a core); "
        f"{result['cycles_per_member']:.0f} cycles per member"
    )
    for k in kernels:
        print(
            f"  {k['kernel'][:60]:60s} insns {k['instructions']:5d}"
            f"  packed {k['packed_fp64_arith']:4d}  scalar {k['scalar_fp64_arith']:4d}"
            f"  wide-reg {k['wide_register_insns']:4d}  calls {k['calls']:3d}"
        )
    print(f"wrote {write_result(f'emitted_code_jax-{jax.__version__}', result)}")
    shutil.rmtree(dump, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
