"""``Chains``: what ``sample()`` returns — draws, per-step info, the adapted sampler, costs."""

from __future__ import annotations

import csv
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from torch import Tensor

from genmcmc import diagnostics
from genmcmc.samplers.base import Sampler

__all__ = ["Chains", "Checkpoint", "Summary"]

E_BFMI_LOW = 0.3  # Stan's and ArviZ's warning threshold


class Checkpoint(NamedTuple):
    """What continuing a run needs: ``sample(target, None, checkpoint, n)`` goes on where the
    run stopped. Save it with ``torch.save`` and read it with ``torch.load(path,
    weights_only=False)`` (it holds the sampler object; load only files you trust)."""

    sampler: Sampler  # frozen after warm-up
    state: NamedTuple  # the sampler State of every chain after the last step
    generator_state: Tensor  # the random stream after the last step (Generator.get_state())


@dataclass
class Chains:
    """The result of :func:`genmcmc.sample`.

    Attributes:
        samples: ``[draws, chains, *event]`` kept draws (``None`` when ``store=False``).
        info: per-step sampler info, each ``[draws, chains]`` (e.g. ``accept_prob``).
        sampler: the sampler as it ran after warm-up, adapted parameters frozen.
        num_warmup, thin: as passed to ``sample()``.
        wall_time: seconds spent in the sampling loop (warm-up included).
        num_grad_evals: score evaluations per chain, warm-up included (its step-size
            heuristic's probes too; for ``nuts`` and jittered trajectories, the mean over
            chains of the leapfrog steps each took).
        num_steps: transitions per chain, warm-up included.
        state: the sampler State of every chain after the last step.
        generator_state: the random stream after the last step.

    ``sample(target, None, chains, n)`` continues the run (:meth:`checkpoint` keeps just
    what that needs).
    """

    samples: Tensor | None
    info: dict[str, Tensor]
    sampler: Sampler
    num_warmup: int
    thin: int
    wall_time: float
    num_grad_evals: int | float
    num_steps: int
    state: NamedTuple | None = None
    generator_state: Tensor | None = None
    name: str = "x"  # the variable's name in summaries and ArviZ

    @property
    def params(self) -> dict:
        """The sampler's parameters after warm-up (adapted step size, mass matrix, …)."""
        return self.sampler.params()

    @property
    def acceptance_rate(self) -> Tensor | None:
        """``[chains]`` mean acceptance probability over the kept draws."""
        accept = self.info.get("accept_prob")
        return None if accept is None else accept.float().mean(dim=0)

    def checkpoint(self) -> Checkpoint:
        """The frozen sampler, the final states and the random stream: all a continuation
        needs, without the draws."""
        if self.state is None:
            raise ValueError("these Chains hold no final state to continue from")
        return Checkpoint(self.sampler, self.state, self.generator_state)

    def e_bfmi(self) -> Tensor:
        """``[chains]`` E-BFMI of the kept draws (samplers whose Info has ``energy``)."""
        if "energy" not in self.info:
            raise ValueError(f"{self.sampler.name!r} records no energy; E-BFMI needs hmc/nuts")
        return diagnostics.e_bfmi(self.info["energy"])

    def summary(self, max_rows: int = 50) -> Summary:
        """Per-coordinate mean, sd, MCSE, bulk/tail ESS and R-hat, plus sampler statistics."""
        if self.samples is None:
            raise ValueError(
                "no draws were stored (sample(..., store=False)); nothing to summarise"
            )
        stats = diagnostics.summarize(self.samples.double())
        event_shape = self.samples.shape[2:]
        names = [
            f"{self.name}[{','.join(map(str, i))}]" if i else self.name
            for i in itertools.product(*map(range, event_shape))
        ]
        columns = {key: value.reshape(-1).cpu() for key, value in stats.items()}
        ess_per_s = columns["ess_bulk"].min().item() / max(self.wall_time, 1e-12)
        footer = {
            "chains": self.samples.shape[1],
            "draws": self.samples.shape[0],
            "wall_time_s": round(self.wall_time, 3),
            "grad_evals": self.num_grad_evals,
            "min_ess_bulk_per_s": round(ess_per_s, 2),
        }
        for key in ("accept_prob", "divergent", "num_nonfinite"):
            if key in self.info:
                value = self.info[key].double()
                footer[key] = (
                    round(value.mean().item(), 4)
                    if key == "accept_prob"
                    else int(value.sum().item())
                )
        footer.update(self._tree_statistics())
        per_chain = {}
        if "energy" in self.info and self.info["energy"].shape[0] >= 2:
            per_chain["e_bfmi"] = [round(v, 3) for v in self.e_bfmi().cpu().tolist()]
        if "divergent" in self.info:
            per_chain["divergent"] = self.info["divergent"].sum(0).cpu().tolist()
        return Summary(names, columns, footer, max_rows, per_chain)

    def _tree_statistics(self) -> dict:
        """NUTS's tree-depth histogram and max-depth hits; E-BFMI where energies exist."""
        out = {}
        if "tree_depth" in self.info:
            depth = self.info["tree_depth"].flatten().cpu()
            counts = depth.bincount()
            out["tree_depth"] = {d: int(n) for d, n in enumerate(counts.tolist()) if n}
            max_depth = getattr(self.sampler, "max_tree_depth", None)
            out["max_tree_depth_hits"] = int((depth >= max_depth).sum()) if max_depth else 0
        if "energy" in self.info and self.info["energy"].shape[0] >= 2:
            bfmi = self.e_bfmi().cpu()
            out["e_bfmi_min"] = round(bfmi.min().item(), 3)
            out[f"chains_e_bfmi<{E_BFMI_LOW}"] = int((bfmi < E_BFMI_LOW).sum())
        return out

    def to_arviz(self):
        """An ``arviz.InferenceData`` with posterior ``x (chain, draw, *event)`` and the info as
        sample_stats (ArviZ's layout is chain-first)."""
        try:
            import arviz as az
        except ImportError as err:
            raise ImportError("to_arviz() needs arviz: pip install 'genmcmc[dev]'") from err
        if self.samples is None:
            raise ValueError("no draws were stored (sample(..., store=False))")
        posterior = {self.name: self.samples.transpose(0, 1).detach().cpu().numpy()}
        stats = {k: v.transpose(0, 1).detach().cpu().numpy() for k, v in self.info.items()}
        if int(az.__version__.split(".")[0]) >= 1:
            return az.from_dict({"posterior": posterior, "sample_stats": stats})
        return az.from_dict(posterior=posterior, sample_stats=stats)

    def __repr__(self) -> str:
        shape = None if self.samples is None else tuple(self.samples.shape)
        return (
            f"Chains(samples={shape}, info={sorted(self.info)}, sampler={self.sampler.name},"
            f" wall_time={self.wall_time:.3g}s)"
        )


class Summary:
    """A printable table: one row per coordinate, columns of diagnostics, a footer of run
    statistics, and per-chain statistics (``per_chain``: E-BFMI, divergences)."""

    def __init__(
        self,
        names: list[str],
        columns: dict[str, Tensor],
        footer: dict,
        max_rows: int = 50,
        per_chain: dict[str, list] | None = None,
    ):
        self.names, self.columns, self.footer, self.max_rows = names, columns, footer, max_rows
        self.per_chain = per_chain or {}

    def to_dict(self) -> dict[str, list]:
        return {"name": self.names} | {k: v.tolist() for k, v in self.columns.items()}

    def to_csv(self, path: str | Path) -> None:
        rows = self.to_dict()
        with open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(rows)
            writer.writerows(zip(*rows.values(), strict=True))

    def __str__(self) -> str:
        keys = list(self.columns)
        width = max(8, *(len(n) for n in self.names[: self.max_rows]))
        lines = [f"{'':<{width}} " + " ".join(f"{k:>10}" for k in keys)]
        for i, name in enumerate(self.names[: self.max_rows]):
            lines.append(
                f"{name:<{width}} " + " ".join(f"{self.columns[k][i].item():>10.4g}" for k in keys)
            )
        if len(self.names) > self.max_rows:
            lines.append(f"... {len(self.names) - self.max_rows} more rows (to_csv has all)")
        lines.append("  ".join(f"{k}={v}" for k, v in self.footer.items()))
        for key, values in self.per_chain.items():
            more = f" ... ({len(values)} chains)" if len(values) > self.max_rows else ""
            lines.append(f"per chain {key}: {values[: self.max_rows]}{more}")
        return "\n".join(lines)

    __repr__ = __str__
