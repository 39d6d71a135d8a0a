"""A learned feasibility screen for the GA: which of a few children is most likely feasible in this cell.

A Design-v1 cell rarely admits an arm (1.6 % of the designs a GA at 200 evaluates on the suite's
pool cells are feasible), and the GA spends most of its budget learning that its children are not.
The surrogate is a small network over the env's observation parts (the cell from
:func:`moirs_gym.env.encode_task`, the whole design from :func:`moirs_gym.env.encode_design`) that
outputs the logit of "feasible", fitted by weighted cross-entropy to the evaluations of GA runs
on pool cells (:func:`collect`, :func:`fit`; ``scripts/make_surrogate.py`` does both). With a
screen the GA breeds ``screen_factor`` children per slot and evaluates only the one the surrogate
ranks first (:class:`moirs_gym.agents.ga.GA`), so a budget of evaluations buys more likely-feasible
designs. The ranking needs no calibration: only the order within a cell matters.

File (``*.surrogate.npz``): the weights as float32 arrays and a ``meta`` JSON string, read with
``numpy.load(allow_pickle=False)`` so loading runs no code; ``meta`` names the format, the env's
observation layout version and the feature sizes, and a file for another layout is refused.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from moirs_gym.agents.common import Archive, fitness
from moirs_gym.design import Design
from moirs_gym.env import LAYOUT_VERSION, TASK_KEYS, encode_design, encode_task
from moirs_gym.errors import InputError
from moirs_gym.files import write_atomic
from moirs_gym.task import Task

FORMAT, FORMAT_VERSION = "moirs-gym-surrogate", 1
POS_WEIGHT = 10.0  # feasible examples are rare (~1.6 %): weigh them up so the net does not ignore them


class SurrogateFileError(InputError):
    """A surrogate file that cannot be read, or was made for another observation layout."""


def cell_features(task: Task) -> np.ndarray:
    parts = encode_task(task)
    return np.concatenate([parts[k] for k in TASK_KEYS]).astype(np.float32)  # a file's features: in this order


def _net(cell: int, design: int, hidden: int) -> Any:
    from torch import nn

    class FeasibilityNet(nn.Module):
        """Cell and design embedded apart, then an MLP over both: the logit of "feasible"."""

        def __init__(self) -> None:
            super().__init__()
            self.cell = nn.Sequential(nn.Linear(cell, hidden), nn.ReLU())
            self.design = nn.Sequential(nn.Linear(design, hidden), nn.ReLU())
            self.head = nn.Sequential(
                nn.Linear(2 * hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1)
            )

        def forward(self, c, d):  # noqa: ANN001, ANN202 (torch tensors)
            import torch

            return self.head(torch.cat([self.cell(c), self.design(d)], dim=-1)).squeeze(-1)

    return FeasibilityNet()


@dataclass
class Surrogate:
    """The fitted network and its description (``meta``: sizes, layout version, training figures)."""

    net: Any
    meta: dict[str, Any]

    def scores(self, task: Task, designs: Sequence[Design]) -> np.ndarray:
        """The logit of "feasible" of each design in ``task``'s cell (higher: more likely feasible)."""
        return self.screen(task)(designs)

    def screen(self, task: Task) -> Callable[[Sequence[Design]], np.ndarray]:
        """The GA's ``screen`` for one task: :meth:`scores` of designs, the cell encoded once."""
        import torch

        c = torch.from_numpy(cell_features(task))

        def score(designs: Sequence[Design]) -> np.ndarray:
            if not designs:
                return np.zeros(0)
            d = torch.from_numpy(np.stack([encode_design(x.genes) for x in designs]))
            with torch.no_grad():
                return self.net(c.expand(len(designs), -1), d).numpy().astype(float)

        return score

    def save(self, path: str | Path) -> Path:
        import io

        arrays = {f"w/{k}": v.detach().numpy().astype(np.float32) for k, v in self.net.state_dict().items()}
        buffer = io.BytesIO()
        np.savez_compressed(buffer, meta=np.array(json.dumps(self.meta, sort_keys=True)), **arrays)
        write_atomic(Path(path), buffer.getvalue())
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> Surrogate:
        """Read a surrogate file; a one-line :class:`SurrogateFileError` naming the file if it cannot be used."""
        import torch

        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                weights = {k[2:]: torch.from_numpy(np.array(z[k])) for k in z.files if k.startswith("w/")}
        except FileNotFoundError:
            raise SurrogateFileError(f"surrogate file {path}: no such file") from None
        except (OSError, ValueError, KeyError) as e:
            raise SurrogateFileError(f"surrogate file {path}: not a moirs-gym surrogate file ({e})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
            raise SurrogateFileError(f"surrogate file {path}: not a {FORMAT} file of version {FORMAT_VERSION}")
        if meta.get("layout_version") != LAYOUT_VERSION:
            raise SurrogateFileError(
                f"surrogate file {path}: made for observation layout version {meta.get('layout_version')}, "
                f"this moirs-gym has version {LAYOUT_VERSION}"
            )
        try:
            net = _net(int(meta["cell_features"]), int(meta["design_features"]), int(meta["hidden"]))
            net.load_state_dict(weights)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise SurrogateFileError(f"surrogate file {path}: weights do not fit its description ({e})") from None
        net.eval()
        return cls(net, meta)


def load_surrogate(surrogate: str | Path | Surrogate | None) -> Surrogate | None:
    return Surrogate.load(surrogate) if isinstance(surrogate, (str, Path)) else surrogate


def collect(task: Task, budget: int, seed: int) -> dict[str, Any]:
    """Training data from one cell: every design a GA run of ``budget`` evaluated there, with its label.

    The cell's generating design (Design-v1 cells store it; feasible by construction) is evaluated
    first, so each cell has at least one feasible example.
    """
    from moirs_gym.agents.ga import GA

    with Archive(task, budget + 1) as archive:
        generator = (task.extra or {}).get("generator", {}).get("design")
        if generator:
            archive.evaluate([Design.parse(generator, conventional_only=task.conventional_only)])
        GA(task, archive, np.random.default_rng(seed)).run()
        rows = [[d.format(), bool(e.feasible), fitness(e)] for d, e in archive.evaluations.items()]
    return {"task": task.name, "evaluations": rows}


def collect_cell(job: tuple[str, str, int, int]) -> dict[str, Any]:
    """:func:`collect` on task ``index`` of ``family``'s ``split``, GA seed = the index (picklable, for a pool)."""
    from moirs_gym.distributions import task_by_index

    family, split, index, budget = job
    return {"index": index, **collect(task_by_index(family, split, index), budget, seed=index)}


def _examples(records: Sequence[dict], tasks: Sequence[Task]) -> Iterator[tuple[int, np.ndarray, float]]:
    encoded: dict[str, np.ndarray] = {}  # GA runs share many designs: parse each once
    for i, (record, task) in enumerate(zip(records, tasks, strict=True)):
        for text, feasible, _ in record["evaluations"]:
            if text not in encoded:
                encoded[text] = encode_design(Design.parse(text, conventional_only=task.conventional_only).genes)
            yield i, encoded[text], float(feasible)


def fit(
    records: Sequence[dict],
    tasks: Sequence[Task],
    *,
    epochs: int = 4,
    seed: int = 0,
    hidden: int = 256,
    learning_rate: float = 1e-3,
    batch_size: int = 512,
    held_out: float = 0.1,
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> Surrogate:
    """Fit a surrogate to :func:`collect` records (one per task, same order); the last ``held_out``
    share of the cells is kept out of the fit to measure it (``meta["held_out"]``)."""
    import torch

    torch.manual_seed(seed)
    cells = torch.from_numpy(np.stack([cell_features(t) for t in tasks]))
    index, designs, labels = zip(*_examples(records, tasks), strict=True)
    index_t, designs_t = torch.tensor(index), torch.from_numpy(np.stack(designs))
    labels_t = torch.tensor(labels, dtype=torch.float32)
    n_fit = len(tasks) - (max(1, int(round(held_out * len(tasks)))) if held_out > 0 and len(tasks) > 1 else 0)
    train = torch.nonzero(index_t < n_fit).squeeze(1)
    test = torch.nonzero(index_t >= n_fit).squeeze(1)
    net = _net(cells.shape[1], designs_t.shape[1], hidden)
    optimiser = torch.optim.Adam(net.parameters(), lr=learning_rate)
    loss_of = torch.nn.BCEWithLogitsLoss(pos_weight=torch.tensor(POS_WEIGHT))
    figures: dict[str, float] = {}
    for epoch in range(epochs):
        net.train()
        for batch in train[torch.randperm(len(train))].split(batch_size):
            loss = loss_of(net(cells[index_t[batch]], designs_t[batch]), labels_t[batch])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        net.eval()
        figures = _held_out_figures(net, cells, index_t[test], designs_t[test], labels_t[test])
        if progress is not None:
            progress(epoch + 1, figures)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "layout_version": LAYOUT_VERSION,
        "cell_features": int(cells.shape[1]),
        "design_features": int(designs_t.shape[1]),
        "hidden": hidden,
        "trained_on": {"cells": n_fit, "examples": len(train), "feasible": float(labels_t[train].mean())},
        "fit": {"epochs": epochs, "seed": seed, "learning_rate": learning_rate, "batch_size": batch_size},
        "held_out": {"cells": len(tasks) - n_fit, **figures},
    }
    return Surrogate(net, meta)


def _held_out_figures(net: Any, cells: Any, index: Any, designs: Any, labels: Any) -> dict[str, float]:
    """On the held-out cells: the share of their feasible designs that the surrogate ranks in its top
    quarter of that cell's designs (0.25 would be blind ranking)."""
    import torch

    if not len(index):
        return {"feasible_in_top_quarter": float("nan")}
    with torch.no_grad():
        logits = net(cells[index], designs).numpy()
    index, labels = index.numpy(), labels.numpy()
    captured, total = 0.0, 0.0
    for cell in np.unique(index):
        m = index == cell
        if labels[m].any():
            top = np.argsort(-logits[m], kind="stable")[: max(1, int(m.sum()) // 4)]
            captured += labels[m][top].sum()
            total += labels[m].sum()
    return {"feasible_in_top_quarter": float(captured / total) if total else float("nan")}
