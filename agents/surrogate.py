"""A learned screen for the GA: which of a few designs is most likely feasible, and light, in this cell.

A Design-v1 cell rarely admits an arm (1.5 % of the designs a GA at 200 evaluates on the suite's
pool cells are feasible), and the GA spends most of its budget learning that its children are not.
The surrogate is a small network over the env's observation parts (the cell from
:func:`moirs_gym.env.encode_task`, the whole design from :func:`moirs_gym.env.encode_design`) that
outputs the logit of "feasible" (fitted by weighted cross-entropy) and the ln objective should the
design be feasible (squared error), fitted to the evaluations of GA runs on pool cells
(:func:`collect`, :func:`fit`; ``scripts/make_surrogate.py`` does both). With a screen the GA breeds
``screen_factor`` children per slot and evaluates only the one the surrogate ranks first, and its
final climb tries the neighbours it ranks first (:class:`moirs_gym.agents.ga.GA`), so a budget of
evaluations buys more likely-feasible, lighter designs. Only the order within a cell matters.

File (``*.surrogate.npz``): the weights as float32 arrays and a ``meta`` JSON string, read with
``numpy.load(allow_pickle=False)`` so loading runs no code; ``meta`` names the format, the env's
observation layout version, the module library's fingerprint (:func:`moirs_gym.library.fingerprint`;
none in the shipped file, made for the shipped library) and the feature sizes, and a file for another
layout or library is refused.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from moirs_gym.agents.common import Archive, fitness, gc_paused
from moirs_gym.data import shipped
from moirs_gym.design import Design
from moirs_gym.env import LAYOUT_VERSION, TASK_KEYS, encode_design, encode_designs, encode_task
from moirs_gym.errors import InputError
from moirs_gym.files import write_atomic
from moirs_gym.library import Library, differences, fingerprint, recorded_fingerprint
from moirs_gym.task import Task

if TYPE_CHECKING:
    import torch

FORMAT, FORMAT_VERSION = "moirs-gym-surrogate", 1
# Nm: the floor of the fitted ln objective. A few recorded feasible arms hold with no torque; a floor
# this high (env.MIN_OBJECTIVE, the reward's, is 1e-6) keeps them from dominating the squared error.
FIT_OBJECTIVE_FLOOR = 1e-3
MAX_UNPACKED_BYTES = 1 << 28  # a surrogate file's arrays, unpacked (the shipped one's: 3.6 MB)
POS_WEIGHT = 10.0  # feasible examples are rare (~1.5 %): weigh them up so the net does not ignore them
# The GA's rank key ln P(feasible) - w ln objective: w = 1 ranks by P(feasible) / objective (docs/ppo.md).
OBJECTIVE_WEIGHT = 1.0


class SurrogateFileError(InputError):
    """A surrogate file that cannot be read, or was made for another observation layout."""


class LibraryMismatch(SurrogateFileError):
    """A surrogate file made for another module library than the one in use."""


def cell_features(task: Task) -> np.ndarray:
    """The network's cell input: the task's observation parts as one float32 vector, in ``TASK_KEYS`` order."""
    parts = encode_task(task)
    return np.concatenate([parts[k] for k in TASK_KEYS]).astype(np.float32)  # a file's features: in this order


def _key(out: np.ndarray, objective_weight: float) -> np.ndarray:
    """The rank key of network outputs: the logit alone, or with an objective head ``ln P(feasible) -
    w ln objective`` (the logit less ln POS_WEIGHT is the log-odds before the weighting)."""
    if out.ndim == 1:
        return out
    return -np.logaddexp(0.0, -(out[:, 0] - np.log(POS_WEIGHT))) - objective_weight * out[:, 1]  # logsigmoid


def _shapes(cell: int, design: int, hidden: int, outputs: int) -> dict[str, tuple[int, ...]]:
    """The network's weights (torch ``state_dict`` names) and shapes: cell and design embedded apart, then
    an MLP over both (the logit of "feasible" and, with ``outputs=2``, the predicted ln objective)."""
    layers = {"cell.0": (hidden, cell), "design.0": (hidden, design), "head.0": (hidden, 2 * hidden)}
    layers |= {"head.2": (hidden, hidden), "head.4": (outputs, hidden)}
    return {f"{k}.{p}": s if p == "weight" else s[:1] for k, s in layers.items() for p in ("weight", "bias")}


def _net(cell: int, design: int, hidden: int, outputs: int = 1) -> Any:
    """The torch module of :func:`_shapes`, for fitting (inference runs on the weights in numpy: :func:`_forward`)."""
    from torch import nn

    class FeasibilityNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.cell = nn.Sequential(nn.Linear(cell, hidden), nn.ReLU())
            self.design = nn.Sequential(nn.Linear(design, hidden), nn.ReLU())
            self.head = nn.Sequential(
                nn.Linear(2 * hidden, hidden),
                nn.ReLU(),
                nn.Linear(hidden, hidden),
                nn.ReLU(),
                nn.Linear(hidden, outputs),
            )

        def forward(self, c: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
            import torch

            cell = self.cell(c)  # one cell row for many designs: embedded once (most of the work), then shared
            out = self.head(torch.cat([cell.expand(len(d), -1), self.design(d)], dim=-1))
            return out.squeeze(-1) if outputs == 1 else out

    return FeasibilityNet()


def _linear(w: dict[str, np.ndarray], name: str, x: np.ndarray, relu: bool = True) -> np.ndarray:
    y = x @ w[f"{name}.weight"].T
    y += w[f"{name}.bias"]  # in place: the same sums, one array fewer (thousands of rows a beam search)
    return np.maximum(y, 0.0, out=y) if relu else y


def _forward(w: dict[str, np.ndarray], cell: np.ndarray, designs: np.ndarray) -> np.ndarray:
    """The network of :func:`_net` in numpy on one embedded cell row and many designs. By hand because the
    GA asks about 4 designs at a time, thousands of times a run: torch's call overhead (and its 2 s
    import) cost more than the arithmetic."""
    h = np.concatenate([np.broadcast_to(cell, (len(designs), cell.shape[-1])), _linear(w, "design.0", designs)], 1)
    out = _linear(w, "head.4", _linear(w, "head.2", _linear(w, "head.0", h)), relu=False)
    return out[:, 0] if out.shape[1] == 1 else out


@dataclass
class Surrogate:
    """The fitted network's weights (float32 arrays, torch ``state_dict`` names) and its description
    (``meta``: sizes, layout version, training figures).

    A network with an objective head (``meta["objective"]``) ranks by ``ln P(feasible) -
    objective_weight * ln predicted objective``: likely feasible and light first, which a GA at a
    small budget needs as much as feasibility (its feasible arms are what the score compares).
    """

    weights: dict[str, np.ndarray]
    meta: dict[str, Any]
    objective_weight: float = OBJECTIVE_WEIGHT

    @classmethod
    def from_net(cls, net: Any, meta: dict[str, Any]) -> Surrogate:
        """A surrogate of a trained torch network's weights (as float32 arrays): the screen runs in numpy."""
        return cls({k: v.detach().numpy().astype(np.float32) for k, v in net.state_dict().items()}, meta)

    def net(self) -> Any:
        """The weights as a torch module (for checks against torch; the screen does not need torch)."""
        import torch

        m = self.meta
        net = _net(m["cell_features"], m["design_features"], m["hidden"], 2 if m.get("objective") else 1)
        net.load_state_dict({k: torch.from_numpy(v) for k, v in self.weights.items()})
        return net.eval()

    def scores(self, task: Task, designs: Sequence[Design], objective_weight: float | None = None) -> np.ndarray:
        """Each design's rank key in ``task``'s cell (higher: more likely feasible, and lighter)."""
        return self.screen(task, objective_weight)(designs)

    def screen(self, task: Task, objective_weight: float | None = None) -> Callable[[Sequence[Design]], np.ndarray]:
        """The GA's ``screen`` for one task: :meth:`scores` of designs, the cell encoded once;
        ``objective_weight`` None: the surrogate's own."""
        cell = _linear(self.weights, "cell.0", cell_features(task)[None])
        w = self.objective_weight if objective_weight is None else objective_weight

        def score(designs: Sequence[Design]) -> np.ndarray:
            if not designs:
                return np.zeros(0)
            d = encode_designs([x.genes for x in designs])
            return _key(_forward(self.weights, cell, d), w).astype(float)

        return score

    def save(self, path: str | Path) -> Path:
        """Write the weights and ``meta`` as one compressed ``.npz``, atomically; return the path."""
        import io

        arrays = {f"w/{k}": v.astype(np.float32) for k, v in self.weights.items()}
        buffer = io.BytesIO()
        np.savez_compressed(buffer, meta=np.array(json.dumps(self.meta, sort_keys=True)), **arrays)
        write_atomic(Path(path), buffer.getvalue())
        return Path(path)

    @classmethod
    def load(cls, path: str | Path, library: Library | None = None) -> Surrogate:
        """Read a surrogate file (a shipped one also by its checkout path, ``assets/policies/...``, from any
        folder) made for ``library`` (default: the shipped one); a one-line :class:`SurrogateFileError`
        naming the file if it cannot be used."""
        path = shipped(path)
        try:  # the arrays' unpacked sizes first: a few MB of zeros unpack to GB, all read before any check
            with zipfile.ZipFile(path) as zf:
                unpacked = sum(info.file_size for info in zf.infolist())
        except FileNotFoundError:
            raise SurrogateFileError(f"surrogate file {path}: no such file") from None
        except (OSError, zipfile.BadZipFile, EOFError) as e:
            raise SurrogateFileError(f"surrogate file {path}: not a moirs-gym surrogate file ({e})") from None
        if unpacked > MAX_UNPACKED_BYTES:
            raise SurrogateFileError(
                f"surrogate file {path}: unpacks to {unpacked} bytes, more than a surrogate file may "
                f"({MAX_UNPACKED_BYTES})"
            )
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                weights = {k[2:]: np.array(z[k], dtype=np.float32) for k in z.files if k.startswith("w/")}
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
        made = recorded_fingerprint(meta)  # none in the shipped file: made for the shipped library
        if made is None:
            raise SurrogateFileError(f"surrogate file {path}: its 'library' should map library parts to hashes")
        differ = differences(made, fingerprint(library))
        if differ:
            raise LibraryMismatch(f"surrogate file {path}: made for another module library than this one ({differ})")
        try:
            outputs = 2 if meta.get("objective") else 1  # files without an objective head rank by feasibility
            expected = _shapes(int(meta["cell_features"]), int(meta["design_features"]), int(meta["hidden"]), outputs)
        except (KeyError, TypeError, ValueError) as e:
            raise SurrogateFileError(f"surrogate file {path}: no sizes in its description ({e})") from None
        found = {k: v.shape for k, v in weights.items()}
        if found != expected:
            wrong = sorted(k for k in expected.keys() | found.keys() if found.get(k) != expected.get(k))
            raise SurrogateFileError(f"surrogate file {path}: weights do not fit its description ({', '.join(wrong)})")
        return cls(weights, meta)


def refine(
    task: Task, designs: Sequence[Design], score: Callable[[Sequence[Design]], np.ndarray], width: int, rounds: int
) -> list[Design]:
    """``designs`` and what a beam search over their single-gene neighbours finds, best-scored first.

    The search costs no evaluations: each round scores the neighbours of the ``width`` best-scored
    designs so far and keeps the best ``width``. ``rounds=0`` only ranks ``designs``.
    """
    from moirs_gym.agents.ga import neighbours

    with gc_paused():
        scored = dict(zip(designs, score(designs), strict=True))
        front = sorted(scored, key=scored.__getitem__, reverse=True)[:width]
        expanded: set[Design] = set()  # their neighbours are all scored already
        for _ in range(rounds):
            grow = [d for d in front if d not in expanded]
            expanded.update(grow)
            new = list(dict.fromkeys(n for d in grow for n in neighbours(d, task.conventional_only) if n not in scored))
            if not new:
                break
            scored.update(zip(new, score(new), strict=True))
            # A list, not a set: ties keep this order, where a set's would follow the str hashes (per process).
            front = sorted([*front, *new], key=scored.__getitem__, reverse=True)[:width]
        return sorted(scored, key=scored.__getitem__, reverse=True)


def spread(task: Task, ranked: Sequence[Design], k: int) -> list[Design]:
    """The first ``k`` of ``ranked``, skipping a design one gene from one already picked (the skipped
    ones fill up, in order, if fewer than ``k`` are left). Best-of-K hedges: two designs one gene
    apart tend to fit a cell or fail it together (docs/ppo.md, "The screened generalist")."""
    from moirs_gym.agents.ga import neighbours

    picked: list[Design] = []
    near: set[Design] = set()
    for d in ranked:
        if len(picked) == k:
            break
        if d not in near:
            picked.append(d)
            near.update(neighbours(d, task.conventional_only))
    chosen = set(picked)
    return picked + [d for d in ranked if d not in chosen][: k - len(picked)]


def misfit(task: Task) -> str | None:
    """Why a surrogate cannot read ``task`` (more TSLs or obstacles than the layout holds); None if it can."""
    try:
        encode_task(task)
    except ValueError as e:
        return str(e)
    return None


def load_surrogate(surrogate: str | Path | Surrogate | None) -> Surrogate | None:
    """A surrogate given as a file, loaded; a :class:`Surrogate` or None (no screen) as it is."""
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


def _examples(records: Sequence[dict], tasks: Sequence[Task]) -> Iterator[tuple[int, np.ndarray, float, float]]:
    """(cell, encoded design, feasible, ln objective or 0) of every recorded evaluation."""
    encoded: dict[str, np.ndarray] = {}  # GA runs share many designs: parse each once
    for i, (record, task) in enumerate(zip(records, tasks, strict=True)):
        for text, feasible, fit in record["evaluations"]:
            if text not in encoded:
                encoded[text] = encode_design(Design.parse(text, conventional_only=task.conventional_only).genes)
            yield i, encoded[text], float(feasible), float(np.log(max(fit, FIT_OBJECTIVE_FLOOR))) if feasible else 0.0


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
    objective: bool = True,
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> Surrogate:
    """Fit a surrogate to :func:`collect` records (one per task, same order); the last ``held_out``
    share of the cells is kept out of the fit to measure it (``meta["held_out"]``).

    With ``objective`` a second output is fitted by squared error to the ln objective of the
    feasible examples, so the screen can prefer light arms (:class:`Surrogate`).
    """
    import torch

    torch.manual_seed(seed)
    cells = torch.from_numpy(np.stack([cell_features(t) for t in tasks]))
    index, designs, labels, log_objectives = zip(*_examples(records, tasks), strict=True)
    index_t, designs_t = torch.tensor(index), torch.from_numpy(np.stack(designs))
    labels_t = torch.tensor(labels, dtype=torch.float32)
    log_objectives_t = torch.tensor(log_objectives, dtype=torch.float32)
    n_fit = len(tasks) - (max(1, int(round(held_out * len(tasks)))) if held_out > 0 and len(tasks) > 1 else 0)
    train = torch.nonzero(index_t < n_fit).squeeze(1)
    test = torch.nonzero(index_t >= n_fit).squeeze(1)
    net = _net(cells.shape[1], designs_t.shape[1], hidden, 2 if objective else 1)
    optimiser = torch.optim.Adam(net.parameters(), lr=learning_rate)
    bce = torch.nn.BCEWithLogitsLoss(pos_weight=torch.tensor(POS_WEIGHT))

    def loss_of(out: Any, batch: Any) -> Any:
        if not objective:
            return bce(out, labels_t[batch])
        feasible = labels_t[batch] > 0
        squared = (out[feasible, 1] - log_objectives_t[batch][feasible]) ** 2
        # Per example of the batch and weighted as the feasible ones are in the cross-entropy.
        return bce(out[:, 0], labels_t[batch]) + squared.sum() / max(1, len(batch)) * POS_WEIGHT

    figures: dict[str, float] = {}
    for epoch in range(epochs):
        net.train()
        for batch in train[torch.randperm(len(train))].split(batch_size):
            loss = loss_of(net(cells[index_t[batch]], designs_t[batch]), batch)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        net.eval()
        figures = _held_out_figures(net, cells, index_t[test], designs_t[test], labels_t[test], log_objectives_t[test])
        if progress is not None:
            progress(epoch + 1, figures)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "layout_version": LAYOUT_VERSION,
        "library": fingerprint(),
        "cell_features": int(cells.shape[1]),
        "design_features": int(designs_t.shape[1]),
        "hidden": hidden,
        "objective": objective,
        "trained_on": {"cells": n_fit, "examples": len(train), "feasible": float(labels_t[train].mean())},
        "fit": {"epochs": epochs, "seed": seed, "learning_rate": learning_rate, "batch_size": batch_size},
        "held_out": {"cells": len(tasks) - n_fit, **figures},
    }
    return Surrogate.from_net(net, meta)


def _held_out_figures(
    net: Any, cells: Any, index: Any, designs: Any, labels: Any, log_objectives: Any
) -> dict[str, float]:
    """On the held-out cells: the share of their feasible designs that the rank key places in its
    top quarter of that cell's designs (0.25 would be blind ranking), and the share of the cells
    whose lightest feasible design it places there."""
    import torch

    if not len(index):
        return {"feasible_in_top_quarter": float("nan"), "lightest_in_top_quarter": float("nan")}
    with torch.no_grad():
        keys = _key(net(cells[index], designs).numpy(), OBJECTIVE_WEIGHT)
    index, labels, log_objectives = index.numpy(), labels.numpy(), log_objectives.numpy()
    captured, total, lightest, cells_with = 0.0, 0.0, 0, 0
    for cell in np.unique(index):
        m = np.flatnonzero(index == cell)
        if labels[m].any():
            top = m[np.argsort(-keys[m], kind="stable")[: max(1, len(m) // 4)]]
            captured += labels[top].sum()
            total += labels[m].sum()
            feasible = m[labels[m] > 0]
            lightest += int(feasible[np.argmin(log_objectives[feasible])] in top)
            cells_with += 1
    return {
        "feasible_in_top_quarter": float(captured / total) if total else float("nan"),
        "lightest_in_top_quarter": lightest / cells_with if cells_with else float("nan"),
    }
