"""``genmcmc.viz`` plots headless without touching matplotlib's backend or pyplot state."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap


def test_viz_leaves_the_backend_alone_and_writes_plots(tmp_path):
    """In a fresh interpreter with a non-Agg backend chosen: importing genmcmc.viz and
    plotting neither calls matplotlib.use, nor changes the backend, nor imports pyplot."""
    script = textwrap.dedent(
        f"""
        import sys
        from pathlib import Path
        import matplotlib
        backend = matplotlib.get_backend()

        def refuse(*args, **kwargs):
            raise AssertionError(f"matplotlib.use{{args}} was called")

        matplotlib.use = refuse
        import torch
        from genmcmc.viz import plot_samples, plot_traces

        draws = torch.randn(50, 4, 3, generator=torch.Generator().manual_seed(0))
        out = Path({str(tmp_path)!r})
        paths = [
            plot_samples(draws, out / "samples.png", log_density=lambda x: -x.square().sum(1)),
            plot_traces(draws, out / "traces.png"),
        ]
        assert all(p.read_bytes()[:8] == b"\\x89PNG\\r\\n\\x1a\\n" for p in paths), paths
        assert matplotlib.get_backend() == backend, (backend, matplotlib.get_backend())
        assert "matplotlib.pyplot" not in sys.modules
        """
    )
    run = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "MPLBACKEND": "svg"},
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert {p.name for p in tmp_path.iterdir()} == {"samples.png", "traces.png"}
