"""``--backend {local,ray}``: the same results on Ray as on the local pool, and one error line for bad input.

The Ray tests run against a local Ray this module starts itself (2 CPUs, no dashboard, a small
object store); they are slow (Ray's start-up and its workers' imports). The bad-input tests need no
running Ray: an unknown backend, Ray not installed, a ``RAY_ADDRESS`` where nothing listens.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # train.py and evaluate.py are top-level scripts

import evaluate  # noqa: E402
import train  # noqa: E402
from moirs_gym import backends  # noqa: E402
from moirs_gym.cli import main as cli_main  # noqa: E402
from moirs_gym.outdir import LOCK, MANIFEST, claim_output  # noqa: E402

CASE = str(ROOT / "envs" / "case_I_B.yaml")


def _make_references():
    spec = importlib.util.spec_from_file_location("make_references", ROOT / "scripts" / "make_references.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["make_references"] = module  # a top-level module, as when imported from scripts/
    spec.loader.exec_module(module)
    return module


make_references = _make_references()


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tiny_config(folder: Path) -> Path:
    import yaml

    cfg = train.load_config()  # the designers' package, through train.py (its import name may change)
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=1)
    cfg.update(env={}, eval={"split": "test", "n_tasks": 1, "freq": 32}, checkpoint={"freq": 32})
    path = folder / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _commands(tmp: Path) -> dict[str, tuple]:
    """One command per tool with --backend, as (main, argv without --backend, prog, what it would write)."""
    out = tmp / "out"
    return {
        "design": (cli_main, ["design", "--task", CASE, "--agent", "random", "--budget", "8", "--out", str(out)],
                   "moirs-gym", out),
        "evaluate": (evaluate.main, ["--agents", "random", "--tasks", CASE, "--budget", "8", "--out", str(out)],
                     "evaluate.py", out),
        "train": (train.main, ["--env", "moirs/CaseIA-v0", "--timesteps", "32", "--n-envs", "1", "--seeds", "0,1",
                               "--config", str(_tiny_config(tmp)), "--out", str(out)], "train.py", out),
        "references": (make_references.main, ["--test-tasks", "0", "--budget", "8", "--seeds", "0", "--out", str(out)],
                       "make_references.py", out),
    }  # fmt: skip


# -- bad input: no running Ray needed ----------------------------------------------------------------
@pytest.fixture
def no_ray_running():
    """These tests check what a process that has not joined Ray does."""
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


@pytest.mark.parametrize("tool", ["design", "evaluate", "train", "references"])
def test_unknown_backend_is_one_line(tool, tmp_path, capsys):
    main, argv, prog, out = _commands(tmp_path)[tool]
    assert main([*argv, "--backend", "spark"]) == 2
    line = _error_line(capsys)
    assert line.startswith(f"{prog}: error: --backend 'spark': unknown; expected one of local, ray"), line
    assert not out.exists()


@pytest.mark.parametrize("tool", ["design", "evaluate", "train", "references"])
def test_ray_not_installed_is_one_line_naming_the_extra(tool, tmp_path, capsys, monkeypatch, no_ray_running):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as without the package
    main, argv, prog, out = _commands(tmp_path)[tool]
    assert main([*argv, "--backend", "ray"]) == 2
    line = _error_line(capsys)
    assert (
        line == f'{prog}: error: --backend ray: Ray is not installed; install the extra: pip install "moirs-gym[ray]"'
    )
    assert not out.exists()


@pytest.mark.parametrize("tool", ["design", "evaluate", "train", "references"])
def test_unreachable_ray_address_is_one_line(tool, tmp_path, capsys, monkeypatch, no_ray_running):
    address = f"127.0.0.1:{_free_port()}"  # nothing listens there: Ray itself would retry for minutes
    monkeypatch.setenv("RAY_ADDRESS", address)
    main, argv, prog, out = _commands(tmp_path)[tool]
    assert main([*argv, "--backend", "ray"]) == 2
    line = _error_line(capsys)
    assert line.startswith(f"{prog}: error: RAY_ADDRESS {address}: no Ray cluster reachable there"), line
    assert "ray start --head" in line and not out.exists()


def test_design_refuses_its_out_before_it_starts_ray(tmp_path, capsys, no_ray_running):
    """Ray takes seconds to start: a folder the run may not write is refused first, Ray left unstarted."""
    main, argv, prog, out = _commands(tmp_path)["design"]
    out.mkdir()
    (out / "notes.txt").write_text("the user's")
    assert main([*argv, "--backend", "ray"]) == 2
    assert _error_line(capsys).startswith(f"{prog}: error: --out {out}: "), "not the --out refusal"
    ray = sys.modules.get("ray")
    assert ray is None or not ray.is_initialized()
    assert os.listdir(out) == ["notes.txt"] and sorted(os.listdir(tmp_path)) == ["out", "tiny.yaml"]  # no stage left


@pytest.mark.parametrize("bind", ["127.0.0.1", "0.0.0.0"])
def test_ray_address_of_another_service_is_one_line(bind, tmp_path, capsys, monkeypatch, no_ray_running):
    """A port where a web server listens: ray.init retried it for minutes (to the node's own IP when the
    address is 127.0.0.1, where a loopback-only service is not even reached), now refused in seconds."""
    import http.server

    import ray

    def no_join(*args, **kwargs):
        raise AssertionError("ray.init reached: it retries an address that is not Ray's for minutes")

    class Quiet(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:  # not on the command's stderr
            pass

    monkeypatch.setattr(ray, "init", no_join)
    server = http.server.ThreadingHTTPServer((bind, 0), Quiet)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        address = f"127.0.0.1:{server.server_address[1]}"
        monkeypatch.setenv("RAY_ADDRESS", address)
        main, argv, prog, out = _commands(tmp_path)["evaluate"]
        assert main([*argv, "--backend", "ray"]) == 2
    finally:
        server.shutdown()
        server.server_close()
    line = _error_line(capsys)
    assert line.startswith(f"{prog}: error: RAY_ADDRESS {address}: no Ray cluster there (something else listens"), line
    assert not out.exists()


@pytest.mark.parametrize(
    ("raised", "hinted"),
    [(ConnectionError("GCS version 2.60, this Ray 2.61"), False), (ConnectionError("invalid auth token"), True)],
)
def test_a_refused_join_names_the_token_only_when_ray_says_so(raised, hinted, monkeypatch, no_ray_running):
    pytest.importorskip("ray")
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6379")
    monkeypatch.setattr(backends, "_check_reachable", lambda address: None)

    def init(**kwargs):
        raise raised

    monkeypatch.setattr(backends, "_init", init)
    with pytest.raises(backends.BackendError) as error:
        backends.get("ray")
    assert str(error.value).startswith(f"RAY_ADDRESS 127.0.0.1:6379: cannot join the Ray cluster ({raised})")
    assert ("RAY_AUTH_MODE=token" in str(error.value)) == hinted


def test_backend_options_that_do_not_apply_are_errors(tmp_path, capsys):
    cfg = str(_tiny_config(tmp_path))
    one_run = ["--env", "moirs/CaseIA-v0", "--timesteps", "32", "--config", cfg, "--out", str(tmp_path / "o")]
    for argv, expected in [
        ([*one_run, "--backend", "ray"], "--backend runs the runs of --seeds"),
        ([*one_run, "--seeds", "0,1", "--seed", "3"], "give --seed or --seeds, not both"),
        ([*one_run, "--seeds", "0,x"], "--seeds '0,x': expected an integer"),
        ([*one_run, "--seeds", ","], "--seeds ',': an empty item"),
        ([*one_run, "--seeds", "1,1"], "--seeds '1,1': 1 is given twice"),
        ([*one_run, "--seeds", "0,1", "--resume", cfg], "--resume continues one run"),
    ]:
        assert train.main(argv) == 2
        assert expected in _error_line(capsys)
    study = ["--agents", "random", "--tasks", CASE, "--out", str(tmp_path / "o")]
    assert evaluate.main(["--paper", "--backend", "ray", "--out", str(tmp_path / "o")]) == 2
    assert "--paper does not take --backend" in _error_line(capsys)
    assert evaluate.main(["--combine", str(tmp_path), "--backend", "ray", *study[-2:]]) == 2
    assert "does not take --backend" in _error_line(capsys)
    assert not (tmp_path / "o").exists()


def test_local_pool_keeps_order_and_reports_each_item_once():
    """The local backend's two interfaces, in this process and in two worker processes."""
    for workers in (1, 2):
        with backends.get("local").pool(workers) as pool:
            assert pool.map(_negated, [-3, 1, -2, 5, -7]) == [3, -1, 2, -5, 7]
            assert sorted(pool.as_completed(_negated, [1, 2, -3])) == [(0, -1), (1, -2), (2, 3)]


def _die_or_sleep(seconds: float) -> float:
    """In a worker: 0 kills this process (as the out-of-memory killer would); else sleep that long."""
    import signal
    import time

    if seconds == 0:
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(seconds)
    return seconds


@pytest.mark.parametrize("interface", ["map", "as_completed"])
def test_a_local_worker_killed_mid_item_is_an_error_not_a_hang(interface):
    """A worker killed mid-item: an error at once (a multiprocessing.Pool waited forever for the item)."""
    import time

    start = time.monotonic()
    with backends.get("local").pool(2) as pool:
        run = pool.map if interface == "map" else lambda fn, xs: list(pool.as_completed(fn, xs))
        with pytest.raises(backends.WorkerDied, match="a worker process died"):
            run(_die_or_sleep, [60.0, 0])
    assert time.monotonic() - start < 30.0  # seconds, not the other item's minute: its worker is ended too


# -- on a local Ray ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def local_ray():
    """A local Ray of 2 CPUs for this module: the tools join it instead of starting their own."""
    import ray  # the ray extra: installed by the README's command and .ci/run (no skipping)

    if ray.is_initialized():
        ray.shutdown()
    os.environ.pop("RAY_ADDRESS", None)
    store = backends.RAY_OBJECT_STORE
    # address="local": a new instance, not a cluster some `ray start` left recorded in /tmp/ray
    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=store, logging_level="ERROR")
    yield ray
    ray.shutdown()


def _rows(out: Path) -> list[dict]:
    with open(out / "results.csv") as f:
        return [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(f)]


@pytest.mark.slow
def test_ray_pool_runs_in_ray_workers_in_order(local_ray):
    backend = backends.get("ray")
    assert isinstance(backend, backends.RayBackend) and backend.cpus() == 2
    with backend.pool(2) as pool:
        pids = pool.map(_pid, list(range(6)))
        assert os.getpid() not in pids  # Ray tasks, in Ray's worker processes
        assert sorted(pool.as_completed(_negated, [1, 2, 3])) == [(0, -1), (1, -2), (2, -3)]
    with backend.pool(2, initializer=_remember, initargs=(7,)) as actors:  # stateful: Ray actors
        assert actors.map(_remembered, list(range(9))) == [(7, i) for i in range(9)]


@pytest.mark.slow
def test_a_ray_actor_killed_mid_map_is_the_worker_died_error(local_ray):
    """As a local worker's death: one error naming it, not Ray's ActorDiedError traceback."""
    backend = backends.get("ray")
    with (
        backend.pool(2, initializer=_remember, initargs=(1,)) as actors,
        pytest.raises(backends.WorkerDied, match="a Ray worker died"),
    ):
        actors.map(_die_at, list(range(8)))


@pytest.mark.slow
def test_a_ray_task_that_dies_is_not_retried(local_ray, tmp_path):
    """A retry would write again into a killed seed's run folder (and Ray's memory monitor retries without end)."""
    backend = backends.get("ray")
    with backend.pool(2) as pool, pytest.raises(backends.WorkerDied, match="a Ray worker died"):
        pool.map(_die_once_marked, [str(tmp_path / "attempt")])
    assert len((tmp_path / "attempt").read_text()) == 1  # one attempt: it ran once and was not started again


def _die_once_marked(path: str) -> None:
    with open(path, "a") as f:
        f.write("x")
    os._exit(1)


def _die_at(i: int) -> int:
    if i == 5:
        os._exit(1)  # the actor's process ends, as under a kill -9 or the out-of-memory killer
    return i


def test_actor_shares_fit_on_the_nodes():
    """4 actors on nodes of 2 and 1 CPUs: 0.75 each (a quarter of the total) fits no node's rest."""
    assert backends.actor_share([2, 1], 4) == 0.6666
    assert backends.actor_share([2], 3) == 0.6666 and backends.actor_share([2], 2) == 1.0
    assert backends.actor_share([1, 1, 1], 5) == 0.5
    for nodes, workers in (([2, 1], 4), ([3, 1], 7), ([4, 2, 1], 11), ([2], 3)):
        share = backends.actor_share(nodes, workers)
        assert sum(int(c // share) for c in nodes) >= workers  # every actor has a node


def _pid(_: int) -> int:
    return os.getpid()


def _negated(x: int) -> int:
    return -x


def _remember(value: int) -> None:  # process state (this module reaches Ray's workers by value, not import)
    os.environ["MOIRS_TEST_REMEMBERED"] = str(value)


def _remembered(i: int) -> tuple[int, int]:
    return int(os.environ["MOIRS_TEST_REMEMBERED"]), i


@pytest.mark.slow
def test_evaluator_pool_on_ray_gives_the_local_evaluations(local_ray):
    import numpy as np

    from moirs_gym.design import random_design
    from moirs_gym.evaluator import EvaluatorPool
    from moirs_gym.task import load_task

    task = load_task(CASE)
    rng = np.random.default_rng(3)
    designs = list(dict.fromkeys(random_design(rng) for _ in range(24)))

    def evaluations(pool: EvaluatorPool) -> list[dict]:
        with pool:
            return [{k: v for k, v in e.to_dict().items() if k != "eval_seconds"} for e in pool.map(designs, task, 5)]

    local = evaluations(EvaluatorPool(1))
    with backends.using(backends.get("ray")):
        pool = EvaluatorPool(2)
        assert isinstance(pool._pool, backends.RayPool)  # two Ray actors, each with an evaluator
        on_ray = evaluations(pool)
    assert on_ray == local and any(e["feasible"] for e in local) is not None


@pytest.mark.slow
def test_auto_workers_on_ray_are_one_actor_per_cluster_cpu(local_ray):
    """``--workers auto`` on Ray: the cluster's CPUs (auto_workers knows only this machine's cores)."""
    import numpy as np

    from moirs_gym.design import random_design
    from moirs_gym.evaluator import EvaluatorPool
    from moirs_gym.task import load_task

    task = load_task(CASE)
    design = random_design(np.random.default_rng(4), conventional_only=task.conventional_only)
    with EvaluatorPool(1) as one:
        local = one.map([design], task)[0].to_dict()
    with backends.using(backends.get("ray")), EvaluatorPool("auto") as pool:
        assert isinstance(pool._pool, backends.RayPool) and pool.workers == backends.current().cpus() >= 1
        on_ray = pool.map([design], task)[0].to_dict()
    assert {k: v for k, v in on_ray.items() if k != "eval_seconds"} == {
        k: v for k, v in local.items() if k != "eval_seconds"
    }


@pytest.mark.slow
def test_design_on_ray_returns_the_local_design(local_ray, tmp_path, capsys):
    argv = ["design", "--task", CASE, "--agent", "ga", "--budget", "60", "--population", "12", "--seed", "4"]
    argv += ["--no-verify"]
    local = cli_main([*argv, "--out", str(tmp_path / "local")])
    on_ray = cli_main([*argv, "--workers", "2", "--backend", "ray", "--out", str(tmp_path / "ray")])
    assert local == on_ray
    a, b = (json.loads((tmp_path / d / "design.json").read_text()) for d in ("local", "ray"))
    for key in ("composition", "objective", "feasible", "constraints"):
        assert a[key] == b[key], key
    assert a["run"]["evaluations"] == b["run"]["evaluations"] == 60
    assert (a["run"]["backend"], b["run"]["backend"]) == ("local", "ray")
    capsys.readouterr()
    assert cli_main([*argv, "--workers", "3", "--backend", "ray", "--out", str(tmp_path / "x")]) == 2
    assert "--workers 3: more than the Ray cluster's 2 CPUs" in _error_line(capsys)


@pytest.mark.slow
def test_design_runs_on_ray_are_the_local_runs(local_ray, tmp_path):
    argv = ["design", "--task", CASE, "--agent", "ga", "--budget", "40", "--population", "10", "--runs", "2"]
    argv += ["--no-verify", "--surrogate", "none"]
    cli_main([*argv, "--workers", "1", "--out", str(tmp_path / "local")])
    cli_main([*argv, "--workers", "2", "--backend", "ray", "--out", str(tmp_path / "ray")])
    a, b = (json.loads((tmp_path / d / "design.json").read_text()) for d in ("local", "ray"))
    assert (a["composition"], a["front"]) == (b["composition"], b["front"])
    drop = lambda runs: [{k: v for k, v in r.items() if k != "seconds"} for r in runs]  # noqa: E731
    assert drop(a["run"]["params"]["runs"]) == drop(b["run"]["params"]["runs"])
    assert [r["seed"] for r in a["run"]["params"]["runs"]] == [0, 1] and b["run"]["backend"] == "ray"


def _interrupted_study(argv: list[str], out: str, finished: Path, k: int) -> None:
    """``out`` as a study of ``argv`` interrupted after its first ``k`` runs: the rows of ``finished``'s study."""
    jobs = evaluate.make_jobs(evaluate.build_parser().parse_args([*argv, "--out", out]))
    rows = json.loads((finished / "results.json").read_text())["runs"]
    with claim_output(out, evaluate.TOOL, staged=False, owns=(*evaluate.RESULT_FILES, evaluate.JOURNAL)) as claim:
        lines = [json.dumps({"job": evaluate._job_fields(j), "row": r}) for j, r in zip(jobs[:k], rows, strict=False)]
        (claim.path / evaluate.JOURNAL).write_text("".join(line + "\n" for line in lines))


@pytest.mark.slow
@pytest.mark.parametrize("tasks", ["distribution", "file"])
def test_study_on_ray_matches_the_local_pool_and_resumes_its_journal(local_ray, tasks, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a relative task path: the Ray tasks get it made absolute
    Path("cell.yaml").write_text(Path(CASE).read_text())
    argv = ["--agents", "ga,random", "--budget", "20,40", "--seeds", "0,1"]
    if tasks == "distribution":
        argv += ["--distribution", "random-clutter", "--n-tasks", "2"]
    else:  # and a policy of the user's by a relative path: each row names it alike, on both backends
        from moirs_gym.data import SHIPPED_POLICY

        Path("mine.policy.zip").write_bytes(SHIPPED_POLICY.read_bytes())
        argv = ["--agents", "ga,random,ppo", "--model", "mine.policy.zip", *argv[2:], "--tasks", "cell.yaml"]
    assert evaluate.main([*argv, "--jobs", "2", "--out", "local"]) == 0
    assert evaluate.main([*argv, "--backend", "ray", "--out", "ray"]) == 0
    # agents x budgets x seeds x tasks; ppo's zero-shot runs once (it draws nothing), its best-of-K per seed
    runs = 2 * 2 * 2 * 2 if tasks == "distribution" else 2 * 2 * 2 + 1 + 2 * 2
    assert _rows(Path("ray")) == _rows(Path("local")) and len(_rows(Path("local"))) == runs
    if tasks == "file":
        mine = str((tmp_path / "mine.policy.zip").resolve())  # by its absolute path, however it was given
        assert {r["model"] for r in _rows(Path("ray"))} == {"", mine}  # csv: "" for no policy
    _interrupted_study(argv, "resumed", Path("local"), 3)
    capsys.readouterr()
    assert evaluate.main([*argv, "--backend", "ray", "--out", "resumed"]) == 0  # the same command resumes it
    assert "reusing 3 finished runs" in capsys.readouterr().err
    assert _rows(Path("resumed")) == _rows(Path("local"))
    assert not Path("resumed", evaluate.JOURNAL).exists()


@pytest.mark.slow
def test_references_on_ray_match_the_local_ones(local_ray, tmp_path):
    argv = ["--test-tasks", "0", "--budget", "12", "--seeds", "0,1"]
    assert make_references.main([*argv, "--out", str(tmp_path / "local")]) == 0
    assert make_references.main([*argv, "--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    a, b = (json.loads((tmp_path / d / make_references.OUTPUT).read_text()) for d in ("local", "ray"))
    assert a == b and len(a["tasks"]) == len(make_references.CASES)


@pytest.mark.slow
def test_train_seeds_on_ray_one_run_folder_per_seed(local_ray, tmp_path, monkeypatch, capsys):
    import yaml

    monkeypatch.chdir(tmp_path)
    config = _tiny_config(tmp_path).name  # relative: each Ray task gets absolute paths
    argv = ["--env", "moirs/CaseIA-v0", "--timesteps", "32", "--n-envs", "1", "--config", config, "--seeds", "3,5"]
    assert train.main([*argv, "--backend", "ray", "--out", "runs"]) == 0
    said = capsys.readouterr().out
    for seed in (3, 5):
        run = tmp_path / "runs" / f"seed-{seed}"
        assert f"seed {seed}: model {run / 'model.policy.zip'}" in said
        record = yaml.safe_load((run / "config.yaml").read_text())
        assert record["args"]["seed"] == seed and record["timesteps"] == 32
        # this process's call, not the Ray worker's command line
        assert record["command"].startswith(f"train.main({[*argv, '--backend', 'ray', '--out', 'runs']!r}) in ")
    # The parent owns each seed folder's own files (not whole folders, so a file of the user's there is foreign).
    owned = sorted(f"seed-{s}/{f}" for s in (3, 5) for f in (*train.RUN_FILES, MANIFEST, LOCK))
    assert json.loads((tmp_path / "runs" / ".moirs-gym.json").read_text())["files"] == owned
    assert train.main([*argv, "--backend", "ray", "--out", "runs"]) == 2  # an earlier run: --overwrite replaces it
    assert "holds an earlier train.py run" in _error_line(capsys)
    assert train.main([*argv, "--n-envs", "3", "--backend", "ray", "--out", "other"]) == 2
    assert "--n-envs 3: more than the 2 CPUs of the Ray cluster's largest node" in _error_line(capsys)
    assert sorted(os.listdir(tmp_path)) == ["runs", "tiny.yaml"]


def _ray_task_pids(name: str) -> list[int]:
    """The processes whose title Ray set to its task ``name`` (``ray::NAME``) while they run it."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().startswith(f"ray::{name}".encode()):
                pids.append(int(proc.name))
        except OSError:  # it ended meanwhile
            pass
    return pids


@pytest.mark.slow
def test_a_seed_killed_on_ray_ends_the_run_with_how_to_resume_each_seed(local_ray, tmp_path, capsys):
    """Not retried into its own half-written folder: one error line, then each unfinished seed's resume command."""
    config = _tiny_config(tmp_path)
    first = tmp_path / "runs" / "seed-3" / "checkpoints" / "ppo_32_steps.policy.zip"

    killed = []

    def kill_a_seed() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (first.exists() and _ray_task_pids("_train_one")):
            time.sleep(0.1)
        for pid in _ray_task_pids("_train_one")[:1]:
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    killer = threading.Thread(target=kill_a_seed)
    killer.start()
    argv = ["--env", "moirs/CaseIA-v0", "--timesteps", "20000", "--n-envs", "1", "--config", str(config)]
    code = train.main([*argv, "--seeds", "3,5", "--backend", "ray", "--out", str(tmp_path / "runs")])
    killer.join()
    assert killed, "no Ray task to kill: the runs ended first"
    err = capsys.readouterr().err
    assert code == 2 and "error: a Ray worker died" in err, err
    for seed in (3, 5):  # each started seed is named, with the command that continues it where it can
        if (tmp_path / "runs" / f"seed-{seed}").is_dir():
            assert f"train.py: seed {seed} interrupted" in err, err
    assert f"--seed 3 --out {tmp_path / 'runs' / 'seed-3'} --resume " in err, err


def _in_session(session: int, command: str) -> int | None:
    """A process of ``session`` whose program ends with ``command`` (the study's local Ray stays in its session)."""
    for proc in Path("/proc").iterdir():
        try:
            program = (proc / "cmdline").read_bytes().split(b"\0")[0].strip() if proc.name.isdigit() else b""
            if program.endswith(command.encode()) and os.getsid(int(proc.name)) == session:
                return int(proc.name)
        except OSError:  # it ended meanwhile
            pass
    return None


def _script_env(**extra: str) -> dict[str, str]:
    """The environment of a checkout's script run in a subprocess: this checkout importable, no RAY_ADDRESS
    (its own local Ray)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    env.pop("RAY_ADDRESS", None)
    return {**env, **extra}


def _run_until(command: list[str], env: dict, ready: Callable[[int], bool], then: Callable[[int], None]):
    """Run ``command`` in a session of its own; once ``ready(pid)`` (or it ended, or 120 s), ``then(pid)``.
    Returns (exit status, stderr)."""
    import subprocess

    run = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not ready(run.pid) and run.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        then(run.pid)
        _, err = run.communicate(timeout=240)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
    return run.returncode, err


@pytest.mark.slow
@pytest.mark.parametrize(
    "tool, loss", [("evaluate", "memory-monitor"), ("evaluate", "raylet-killed"), ("references", "memory-monitor")]
)
def test_a_run_whose_ray_worker_or_node_is_lost_is_one_line_and_a_rerun_finishes(tool, loss, tmp_path):
    """Ray's memory monitor killing a run's task (OutOfMemoryError), or the raylet dying under it
    (LocalRayletDiedError: the cluster stopped), is the one WorkerDied line, not Ray's traceback, and then,
    as after a Ctrl-C, that the same command finishes the study (its journal keeps the finished runs)."""
    import subprocess

    env = _script_env()
    # memory-monitor: every task is over a threshold of 1 % of the node's memory
    lossy = (
        _script_env(RAY_memory_usage_threshold="0.01", RAY_memory_monitor_refresh_ms="100")
        if loss == "memory-monitor"
        else env
    )
    out = tmp_path / "study"
    if tool == "evaluate":
        prog, script = "evaluate.py", [str(ROOT / "evaluate.py"), "--agents", "ga", "--tasks", CASE]
    else:
        prog, script = "make_references.py", [str(ROOT / "scripts" / "make_references.py"), "--test-tasks", "0"]
    command = [sys.executable, *script, "--budget", "1000", "--seeds", "0,1,2,3", "--backend", "ray", "--out", str(out)]
    task = "ray::run_job" if tool == "evaluate" else "ray::run_record"

    def kill_raylet(pid: int) -> None:  # a run under way, so the study waits on Ray's raylet
        if loss == "raylet-killed":
            raylet = _in_session(pid, "/raylet")
            assert raylet is not None, "no raylet of the study's local Ray"
            os.kill(raylet, signal.SIGKILL)

    ready = (lambda pid: True) if loss == "memory-monitor" else (lambda pid: _in_session(pid, task) is not None)
    code, err = _run_until(command, lossy, ready, kill_raylet)
    lost = "OutOfMemoryError" if loss == "memory-monitor" else "LocalRayletDiedError"
    assert code == 2 and "Traceback" not in err, err[-3000:]
    error, how = err.strip().splitlines()[-2:]
    assert error.startswith(f"{prog}: error: a Ray worker died ({lost}: "), err[-3000:]
    assert how == f"{prog}: stopped (a worker died); rerun the same command to finish (finished runs are kept)"
    if loss == "raylet-killed":
        again = subprocess.run(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        assert again.returncode == 0 and len(_rows(out)) == 4, again.stderr[-3000:]


@pytest.mark.slow
def test_sigterm_stops_a_study_on_ray_as_ctrl_c_does(tmp_path):
    """ray.init set Ray's own SIGTERM handler over the command's: the study ended with status 1 and a crash
    report of Ray's C++ core, not the Ctrl-C line that says a rerun finishes it."""
    out = tmp_path / "study"
    study = [sys.executable, str(ROOT / "evaluate.py"), "--agents", "ga", "--tasks", CASE, "--budget", "3000"]
    study += ["--seeds", "0,1,2,3", "--backend", "ray", "--out", str(out)]
    running = lambda pid: _in_session(pid, "ray::run_job") is not None  # noqa: E731
    code, err = _run_until(study, _script_env(), running, lambda pid: os.kill(pid, signal.SIGTERM))
    assert code == 130, err[-3000:]
    assert err.strip().splitlines()[-1] == (
        "evaluate.py: interrupted; rerun the same command to finish (finished runs are kept)"
    ), err[-3000:]
    assert (out / "runs.partial.jsonl").is_file()


@pytest.mark.slow
def test_seeds_interrupted_on_ray_before_a_checkpoint_name_only_their_files(tmp_path):
    """A seed's Ray task, cancelled under a Ctrl-C, leaves its run folder's lock file (freed by the kernel):
    the line of what the folder holds listed it among the run's files."""
    import yaml

    config = yaml.safe_load(_tiny_config(tmp_path).read_text())
    config["checkpoint"]["freq"] = 10**6  # no checkpoint before the Ctrl-C
    (tmp_path / "late.yaml").write_text(yaml.safe_dump(config))
    runs = tmp_path / "runs"
    command = [sys.executable, str(ROOT / "train.py"), "--env", "moirs/CaseIA-v0", "--timesteps", "20000"]
    command += ["--n-envs", "1", "--config", str(tmp_path / "late.yaml"), "--seeds", "3,5", "--backend", "ray"]
    started = lambda pid: (runs / "seed-5" / "tb").is_dir()  # noqa: E731
    code, err = _run_until(
        [*command, "--out", str(runs)], _script_env(), started, lambda pid: os.kill(pid, signal.SIGINT)
    )
    lines = [line for line in err.splitlines() if "interrupted before the first checkpoint" in line]
    assert code == 130 and len(lines) == 2, err[-3000:]
    assert all(LOCK not in line and MANIFEST in line for line in lines), lines


@pytest.mark.slow
def test_study_joins_the_cluster_at_ray_address(tmp_path):
    """A cluster started with ``ray start --head`` (on this machine, with its own token): evaluate.py joins it
    through RAY_ADDRESS, and gives the local pool's results."""
    import secrets
    import signal
    import subprocess
    import time

    port = _free_port()
    cli = Path(sys.executable).with_name("ray")  # the ray command of this Python's Ray
    cli = str(cli) if cli.is_file() else "ray"
    auth = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(16)}  # never the user's ~/.ray token
    env = {**os.environ, **auth, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    env.pop("RAY_ADDRESS", None)
    head = subprocess.Popen(
        [cli, "start", "--head", "--block", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
         f"--object-store-memory={backends.RAY_OBJECT_STORE}", "--disable-usage-stats"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert head.poll() is None and time.monotonic() < deadline, "ray start --head did not come up"
                time.sleep(0.5)
        study = [sys.executable, str(ROOT / "evaluate.py"), "--agents", "random,ga", "--tasks", CASE]
        study += ["--budget", "12", "--seeds", "0,1"]
        local = subprocess.run([*study, "--jobs", "2", "--out", str(tmp_path / "local")], env=env, capture_output=True)
        assert local.returncode == 0, local.stderr[-2000:]
        joined = {**env, "RAY_ADDRESS": f"127.0.0.1:{port}"}
        on_ray = [*study, "--backend", "ray", "--out", str(tmp_path / "ray")]
        run = subprocess.run(on_ray, env=joined, capture_output=True)
        assert run.returncode == 0, run.stderr[-2000:]
        assert _rows(tmp_path / "ray") == _rows(tmp_path / "local") and len(_rows(tmp_path / "local")) == 4
        wrong = {**joined, "RAY_AUTH_TOKEN": secrets.token_hex(16)}  # another cluster's token: refused, one line
        refused = subprocess.run([*study, "--backend", "ray", "--out", str(tmp_path / "x")], env=wrong, text=True,
                                 capture_output=True)  # fmt: skip
        assert refused.returncode == 2 and not (tmp_path / "x").exists()
        assert f"evaluate.py: error: RAY_ADDRESS 127.0.0.1:{port}: cannot join the Ray cluster" in refused.stderr
        assert "needs RAY_AUTH_MODE=token and its token here" in refused.stderr, refused.stderr[-1000:]
    finally:
        head.send_signal(signal.SIGTERM)  # `ray start --block` stops the cluster's processes it started
        head.wait(timeout=120)
        current = Path("/tmp/ray/ray_current_cluster")  # where `ray start` recorded this cluster for ray.init()
        if current.is_file() and current.read_text().strip().endswith(f":{port}"):
            current.unlink()
