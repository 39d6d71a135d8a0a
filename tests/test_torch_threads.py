"""torch threads: one per process by default, $MOIRS_GYM_TORCH_THREADS or train.py --torch-threads otherwise."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # train.py is a top-level script

import train  # noqa: E402
from moirs_gym.agents.torch_threads import TORCH_THREADS_VARIABLE, torch_thread_count, torch_threads  # noqa: E402
from moirs_gym.errors import InputError  # noqa: E402


def test_one_thread_unless_the_variable_or_the_caller_says_otherwise(monkeypatch):
    monkeypatch.delenv(TORCH_THREADS_VARIABLE, raising=False)
    assert torch_thread_count() == 1
    monkeypatch.setenv(TORCH_THREADS_VARIABLE, "3")
    assert torch_thread_count() == 3 and torch_thread_count(2) == 2
    for bad in ("0", "two", "1000"):
        monkeypatch.setenv(TORCH_THREADS_VARIABLE, bad)
        with pytest.raises(InputError) as error:
            torch_thread_count()
        assert str(error.value) == f"{TORCH_THREADS_VARIABLE}: expected an integer in 1..64, got {bad!r}"


def test_a_designer_gives_torch_back_its_thread_count(monkeypatch):
    monkeypatch.delenv(TORCH_THREADS_VARIABLE, raising=False)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with torch_threads() as count:
            assert count == torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_train_takes_torch_threads_and_defaults_to_one(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv(TORCH_THREADS_VARIABLE, raising=False)
    args = train.parse_args(["--timesteps", "10", "--out", str(tmp_path / "run")])
    train.check_args(args)
    assert args.torch_threads == 1
    assert train.parse_args(["--timesteps", "10", "--out", str(tmp_path), "--torch-threads", "2"]).torch_threads == 2
    with pytest.raises(SystemExit):
        train.parse_args(["--timesteps", "10", "--out", str(tmp_path), "--torch-threads", "0"])
    assert "--torch-threads" in capsys.readouterr().err


def test_the_screened_ga_runs_its_screen_on_one_blas_thread():
    from threadpoolctl import threadpool_info

    from moirs_gym.agents.ga import run_ga
    from moirs_gym.agents.surrogate import Surrogate
    from moirs_gym.data import DENSE_SURROGATE
    from moirs_gym.distributions import task_by_index

    # numpy's own BLAS (the one the screen's products run on; another library may load during the run)
    blas = lambda: {i["num_threads"] for i in threadpool_info() if "numpy" in i["filepath"]}  # noqa: E731
    seen: list[set[int]] = []

    class Watched(Surrogate):
        def screen(self, task, objective_weight=None):
            score = super().screen(task, objective_weight)
            return lambda designs: (seen.append(blas()), score(designs))[1]

    shipped = Surrogate.load(DENSE_SURROGATE)
    before = blas()
    assert len(before) == 1
    run_ga(
        task_by_index("random-dense", "test", 0),
        budget=30,
        population=10,
        surrogate=Watched(shipped.weights, shipped.meta),
    )
    assert seen and all(s == {1} for s in seen) and blas() == before  # and given back
