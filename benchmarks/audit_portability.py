"""Portability of the determinism audit on one machine: re-score each shipped session
under OpenBLAS kernels and thread counts, audit each re-run against the original and
against the re-run of the default kernel, and print the verdicts and largest differences.

    python benchmarks/audit_portability.py [session.mcap ...]

Each re-run is a separate process (``lfdlog rescore``), since OpenBLAS reads
``OPENBLAS_CORETYPE`` and ``OPENBLAS_NUM_THREADS`` when it loads.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "tests" / "data").glob("*.mcap")) + sorted((ROOT / "sessions").glob("*.mcap"))
SETUPS = {"default, 2 threads": {}, "default, 1 thread": {"OPENBLAS_NUM_THREADS": "1"},
          "Sandybridge, 2 threads": {"OPENBLAS_CORETYPE": "Sandybridge"},
          "Sandybridge, 1 thread": {"OPENBLAS_CORETYPE": "Sandybridge", "OPENBLAS_NUM_THREADS": "1"}}


def rescore(src: Path, out: Path, env: dict[str, str]) -> None:
    subprocess.run([sys.executable, "-m", "lfdlog.cli", "rescore", str(src), "--out", str(out), "--quiet", "--unsigned"],
                   env={**os.environ, "OPENBLAS_NUM_THREADS": "2", **env}, check=False, capture_output=True)


def main(paths: list[Path]) -> None:
    from lfdlog.audit import compare

    with tempfile.TemporaryDirectory() as tmp:
        for src in paths:
            runs = {}
            for name, env in SETUPS.items():
                out = Path(tmp) / f"{src.stem}-{len(runs)}.mcap"
                rescore(src, out, env)
                runs[name] = out
                kernel = compare(src, out).environments[1]
                blas = "; ".join(v for k, v in sorted(kernel.items()) if k.startswith("openblas"))
                print(f"{src.name} under {name} ({blas}):")
                print(f"  vs the recorded file: {compare(src, out).verdict()}")
                if name != "default, 2 threads":
                    print(f"  vs the default re-run: {compare(runs['default, 2 threads'], out).verdict()}")


if __name__ == "__main__":
    main([Path(p) for p in sys.argv[1:]] or SHIPPED)
