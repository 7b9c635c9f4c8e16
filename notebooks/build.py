"""Regenerate and execute the notebooks: each ``notebooks/NN_name.py`` (a jupytext percent
script, the reviewable source) becomes ``notebooks/NN_name.ipynb`` with its outputs, executed
by a Jupyter kernel (nbclient) in ``notebooks/``, its figures saved to ``docs/img``.

    python notebooks/build.py                # every notebook (make notebooks)
    python notebooks/build.py 02_mcmc        # the ones named
    python notebooks/build.py --quick        # smoke run (GENMCMC_QUICK=1): nothing is written

A cell that raises stops the build with the notebook's name and the cell's traceback; a
notebook over ``MAX_BYTES`` is an error (its figures are too many or too large).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

NOTEBOOKS = Path(__file__).resolve().parent
ROOT = NOTEBOOKS.parent
MAX_BYTES = 1_000_000  # GitHub renders notebooks up to a few MB; each stays well under this


def sources() -> list[Path]:
    """The notebook sources, in order: ``notebooks/NN_name.py``."""
    return sorted(NOTEBOOKS.glob("[0-9][0-9]_*.py"))


def execute(source: Path, quick: bool, figures: Path, timeout: int = 900):
    """The notebook of ``source`` (jupytext), executed; raises nbclient's CellExecutionError."""
    import jupytext
    from nbclient import NotebookClient

    notebook = jupytext.read(source)
    env = {  # progress bars would print into the saved outputs
        "GENMCMC_QUICK": "1" if quick else "0",
        "GENMCMC_FIGURES": str(figures),
        "TQDM_DISABLE": "1",
    }
    saved = {k: os.environ.get(k) for k in [*env, "MPLBACKEND"]}
    os.environ.update(env)
    os.environ.pop("MPLBACKEND", None)  # the kernel's inline backend draws the figures
    try:
        client = NotebookClient(
            notebook,
            timeout=timeout,
            kernel_name="python3",
            record_timing=False,
            resources={"metadata": {"path": str(NOTEBOOKS)}},
        )
        client.execute()
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    return notebook


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="notebooks to build (default: all), e.g. 02_mcmc")
    parser.add_argument("--quick", action="store_true", help="smoke run; writes nothing")
    args = parser.parse_args(argv)
    known = {p.stem: p for p in sources()}
    unknown = [n for n in args.names if n not in known]
    if unknown:
        parser.error(f"unknown notebook(s) {', '.join(unknown)}; valid: {', '.join(known)}")
    import nbformat

    for name in args.names or list(known):
        began = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            figures = Path(tmp) if args.quick else ROOT / "docs" / "img"
            notebook = execute(known[name], args.quick, figures)
            text = nbformat.writes(notebook) + "\n"
        size = len(text.encode())
        if size > MAX_BYTES:
            raise SystemExit(f"{name}.ipynb would be {size / 1e6:.2f} MB (> {MAX_BYTES / 1e6} MB)")
        if not args.quick:
            (NOTEBOOKS / f"{name}.ipynb").write_text(text)
        wall = time.perf_counter() - began
        print(f"{name}: executed in {wall:.0f} s, {size / 1e3:.0f} kB", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
