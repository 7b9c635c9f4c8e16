"""What the benchmark scripts share: the machine and load records of a timed section, and
writing their block of ``benchmarks/RESULTS.md``."""

from __future__ import annotations

import contextlib
import os
import platform
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
DISTURBED_CORES = 0.25  # other processes' mean CPU use (cores) above which a section is flagged


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    with contextlib.suppress(OSError):
        cpuinfo = Path("/proc/cpuinfo").read_text().splitlines()
        cpu = next((s.split(":", 1)[1].strip() for s in cpuinfo if s.startswith("model name")), cpu)
    return (
        f"{cpu}, {os.cpu_count()} logical cores ({len(os.sched_getaffinity(0))} usable), "
        f"torch threads {torch.get_num_threads()} (inter-op {torch.get_num_interop_threads()}), "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}"
    )


def git_revision() -> str:
    """The checked-out commit, read from ``.git`` without running git (so the working
    tree's state is not checked)."""
    git = ROOT / ".git"
    with contextlib.suppress(OSError, StopIteration):
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head[:7]
        ref = head[5:]
        if (git / ref).is_file():
            return (git / ref).read_text().strip()[:7]
        packed = (git / "packed-refs").read_text().splitlines()
        return next(s.split()[0][:7] for s in packed if s.endswith(" " + ref))
    return "unknown"


def loadavg() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _busy_seconds() -> float | None:
    """CPU seconds all processes have used since boot (``/proc/stat``), or None."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        busy = sum(fields[:8]) - fields[3] - fields[4]  # all but idle and iowait
        return busy / os.sysconf("SC_CLK_TCK")
    return None


def _own_seconds() -> float:
    t = os.times()
    return t.user + t.system


class Section:
    """A timed section: wall seconds, load average at start and end, and the mean number of
    cores other processes kept busy during it (all busy CPU time minus this process's)."""

    def __init__(self, name: str = ""):
        self.name = name

    def __enter__(self) -> Section:
        self.load_start = loadavg()
        self._busy, self._own = _busy_seconds(), _own_seconds()
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self._t0
        busy = _busy_seconds()
        self.load_end = loadavg()
        self.others = None
        if busy is not None and self._busy is not None and self.wall > 0:
            other = (busy - self._busy) - (_own_seconds() - self._own)
            self.others = max(0.0, other / self.wall)

    @property
    def disturbed(self) -> bool:
        return self.others is not None and self.others > DISTURBED_CORES

    def record(self) -> dict:
        return {
            "wall_s": self.wall,
            "load_start": self.load_start,
            "load_end": self.load_end,
            "others": self.others,
            "disturbed": self.disturbed,
        }


def load_cell(rec: dict) -> str:
    """``load start → end | other cores`` table cells of a :meth:`Section.record`."""
    others = "?" if rec.get("others") is None else f"{rec['others']:.2f}"
    flag = " **disturbed**" if rec.get("disturbed") else ""
    return f"{rec['load_start']} → {rec['load_end']} | {others}{flag}"


def write_block(path: Path, name: str, block: str) -> None:
    """Replace the text between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` of ``path``
    (append the markers if absent); nothing else changes. The file is re-read right before
    writing and replaced atomically."""
    begin_marker, end_marker = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    text = path.read_text() if path.exists() else ""
    begin, end = text.find(begin_marker), text.find(end_marker)
    if begin != -1 and end > begin:
        new = text[: begin + len(begin_marker)] + "\n" + block + "\n" + text[end:]
    elif begin == -1 and end == -1:
        sep = "" if not text or text.endswith("\n\n") else ("\n" if text.endswith("\n") else "\n\n")
        new = f"{text}{sep}{begin_marker}\n{block}\n{end_marker}\n"
    else:
        raise RuntimeError(f"{path}: unbalanced {begin_marker} / {end_marker} markers; fix them")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(new)
    with contextlib.suppress(OSError):
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)
    os.replace(tmp, path)


def save_figure(fig, path: Path, dpi: int = 100) -> Path:
    """Lay out, write (creating the folder) and close a matplotlib figure; returns ``path``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
