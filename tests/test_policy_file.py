"""Policy files load without running code; a stable-baselines3 zip needs --trust-model (real tiny PPO)."""

from __future__ import annotations

import base64
import io
import json
import pickle
import re
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # train.py and evaluate.py are top-level scripts

import evaluate  # noqa: E402
import train  # noqa: E402
from moirs_gym.agents import policy_file  # noqa: E402
from moirs_gym.agents.policy_file import PolicyFileError  # noqa: E402
from moirs_gym.agents.ppo import check_config, export_policy, load_config, load_model, new_model, save_model  # noqa: E402
from moirs_gym.cli import main as cli_main  # noqa: E402
from moirs_gym.design_run import EXIT_NO_DESIGN, EXIT_NOT_VERIFIED  # noqa: E402
from moirs_gym.distributions import task_by_index  # noqa: E402
from moirs_gym.env import LAYOUT_VERSION, DesignEnv  # noqa: E402
from moirs_gym.errors import InputError  # noqa: E402

CASE = str(ROOT / "envs" / "case_I_A.yaml")
SHIPPED = ROOT / "assets" / "policies" / "ppo_design_v1.policy.zip"


class _Payload:
    """Unpickling this runs ``code`` (what a crafted SB3 zip can do to whoever loads it)."""

    def __init__(self, code: str):
        self.code = code

    def __reduce__(self):
        return exec, (self.code,)


def _tiny_config() -> dict:
    cfg = load_config()
    cfg["ppo"].update(n_steps=32, batch_size=16, n_epochs=2)
    cfg["eval"] = {"split": "test", "n_tasks": 1, "freq": 10_000}
    cfg["env"] = {}
    return cfg


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny MaskablePPO trained for 64 steps on case I-A, and its config."""
    cfg = _tiny_config()
    model = new_model(DesignEnv(task="case-I-A"), cfg, seed=5)
    model.learn(64)
    return model, cfg


def _rezip(src: Path, dst: Path, replace: dict[str, bytes | None]) -> Path:
    """A copy of zip ``src`` with entries replaced (or dropped, for None) or added."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for name in zin.namelist():
            if name not in replace:
                zout.writestr(name, zin.read(name))
        for name, data in replace.items():
            if data is not None:
                zout.writestr(name, data)
    return dst


@pytest.fixture(scope="module")
def crafted(trained, tmp_path_factory):
    """A real SB3 zip of the tiny model whose ``data`` holds a pickle that creates ``marker`` when loaded."""
    folder = tmp_path_factory.mktemp("crafted")
    model, _ = trained
    plain = folder / "plain.zip"
    model.save(plain)
    marker = folder / "marker"
    with zipfile.ZipFile(plain) as zf:
        data = json.loads(zf.read("data"))
    blob = base64.b64encode(pickle.dumps(_Payload(f"open({str(marker)!r}, 'w').close()"))).decode()
    data["_payload"] = {":type:": "<class 'NoneType'>", ":serialized:": blob}
    path = _rezip(plain, folder / "crafted.zip", {"data": json.dumps(data).encode()})
    return path, marker


def _one_error(capsys, prog: str) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith(f"{prog}: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_an_sb3_zip_is_refused_without_trust_model_and_runs_nothing(crafted, tmp_path, capsys):
    path, marker = crafted
    design = ["design", "--agent", "ppo", "--model", str(path), "--task", CASE, "--no-verify"]
    assert cli_main([*design, "--samples", "1", "--out", str(tmp_path / "d")]) == 2
    line = _one_error(capsys, "moirs-gym")
    assert "stable-baselines3" in line and "--trust-model" in line
    assert cli_main([*design, "--budget", "2", "--out", str(tmp_path / "d")]) == 2  # the warm start too
    assert "--trust-model" in _one_error(capsys, "moirs-gym")
    argv = ["--model", str(path), "--tasks", CASE, "--budget", "2", "--out", str(tmp_path / "e")]
    for agents in ("ppo", "ppo-search"):
        assert evaluate.main(["--agents", agents, *argv]) == 2
        assert "--trust-model" in _one_error(capsys, "evaluate.py")
    run = ["--env", "moirs/CaseIA-v0", "--timesteps", "64", "--n-envs", "1", "--out", str(tmp_path / "t")]
    assert train.main([*run, "--resume", str(path)]) == 2
    assert "--trust-model" in _one_error(capsys, "train.py")
    # --trust-model alone would be ignored: refused, naming what it needs.
    assert train.main([*run, "--trust-model"]) == 2
    assert "--trust-model lets --resume be a stable-baselines3 zip: it needs --resume" in _one_error(capsys, "train.py")
    assert evaluate.main(["--agents", "ppo-ga", *argv[2:], "--trust-model"]) == 2
    assert "lets --model be a stable-baselines3 zip: it needs --model" in _one_error(capsys, "evaluate.py")
    assert not marker.exists()
    assert not (tmp_path / "d").exists() and not (tmp_path / "t").exists()


def test_trust_model_reads_an_sb3_zip_and_so_runs_its_code(crafted, tmp_path, capsys):
    """What the docs say --trust-model means: the file's code runs (here it only creates a marker)."""
    path, marker = crafted
    marker.unlink(missing_ok=True)
    design = ["design", "--agent", "ppo", "--model", str(path), "--trust-model", "--task", CASE, "--no-verify"]
    assert cli_main([*design, "--samples", "1", "--out", str(tmp_path / "d")]) in (EXIT_NOT_VERIFIED, EXIT_NO_DESIGN)
    assert marker.exists() and (tmp_path / "d" / "design.json").is_file()
    marker.unlink()
    argv = ["--agents", "ppo", "--model", str(path), "--trust-model", "--tasks", CASE, "--budget", "1"]
    assert evaluate.main([*argv, "--out", str(tmp_path / "e")]) == 0
    assert marker.exists()
    marker.unlink()
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(_tiny_config()))
    run = ["--env", "moirs/CaseIA-v0", "--timesteps", "96", "--n-envs", "1", "--config", str(config)]
    assert train.main([*run, "--out", str(tmp_path / "t"), "--resume", str(path), "--trust-model"]) == 0
    assert marker.exists() and (tmp_path / "t" / "model.policy.zip").is_file()
    # The resumed run's own files are policy files: they load without the flag.
    assert load_model(tmp_path / "t" / "model.policy.zip").num_timesteps == 96


def _observations(n: int = 4) -> list[tuple[dict, np.ndarray]]:
    """Observations and masks of a few tasks, part-way into an episode."""
    env = DesignEnv(task="case-I-A")
    out = []
    for i in range(n):
        obs, _ = env.reset(options={"task": task_by_index("random-clutter", "test", i)})
        if i % 2:
            obs, *_ = env.step(int(np.flatnonzero(env.action_masks())[0]))
        out.append((obs, env.action_masks()))
    return out


def _logits(model, obs: dict, mask: np.ndarray) -> torch.Tensor:
    tensor, _ = model.policy.obs_to_tensor(obs)
    with torch.no_grad():
        return model.policy.get_distribution(tensor, action_masks=mask).distribution.logits


def test_a_trusted_sb3_zip_trained_on_the_mask_wrapper_is_one_error_line(tmp_path, capsys):
    """Trained on ActionMaskObservation (an extra "action_mask" key), it crashed the designers with a
    KeyError after the --out folder was made; now it is refused up front, naming both key sets."""
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from moirs_gym.wrappers import ActionMaskObservation

    venv = DummyVecEnv([lambda: ActionMaskObservation(DesignEnv(task=CASE))])
    path = tmp_path / "masked.zip"
    MaskablePPO("MultiInputPolicy", venv, n_steps=8, batch_size=8, device="cpu").save(path)
    argv = ["--agents", "ppo", "--model", str(path), "--trust-model", "--tasks", CASE, "--out", str(tmp_path / "e")]
    assert evaluate.main(argv) == 2
    design = ["design", "--agent", "ppo", "--model", str(path), "--trust-model", "--task", CASE]
    assert cli_main([*design, "--out", str(tmp_path / "d")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all("'action_mask'" in line and "is not DesignEnv's" in line for line in lines)
    assert not (tmp_path / "e").exists() and not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    ("config", "text"),
    [
        ({}, "config: a PPO config needs a 'ppo' mapping"),
        (None, "config: a PPO config needs a 'ppo' mapping"),
        ({"ppo": {"n_step": 32}}, "config: ppo.n_step is not a setting"),
        ({"ppo": {"n_steps": 0}}, "config: ppo.n_steps: expected an integer"),
    ],
)
def test_save_model_refuses_a_config_that_loading_would_refuse(trained, tmp_path, config, text):
    """save_model(config={}) wrote a file that load_model then refused."""
    model, _ = trained
    path = tmp_path / "p.policy.zip"
    with pytest.raises(InputError, match=f"save_model {re.escape(str(path))}: {text}"):
        save_model(model, path, env_id="moirs/CaseIA-v0", config=config)
    assert not path.exists()


def test_save_then_load_gives_the_same_policy_and_optimiser(trained, tmp_path):
    model, cfg = trained
    path = save_model(model, tmp_path / "p.policy.zip", env_id="moirs/CaseIA-v0", config=cfg)
    twice = save_model(model, tmp_path / "q.policy.zip", env_id="moirs/CaseIA-v0", config=cfg)
    assert path.read_bytes() == twice.read_bytes()  # reproducible files
    d = policy_file.read_description(path)
    assert d["format"] == "moirs-gym-policy" and d["layout_version"] == LAYOUT_VERSION
    assert d["env_id"] == "moirs/CaseIA-v0"
    assert d["policy_kwargs"] == {"net_arch": [128, 128], "activation": "tanh"} and d["action_space"] == {"n": 201}
    assert d["observation_space"]["occupancy"] == {"shape": [2048], "dtype": "float32", "low": 0.0, "high": 1.0}
    assert d["num_timesteps"] == 64 and d["config"]["ppo"]["n_steps"] == 32

    again = load_model(path, training=True)
    assert again.num_timesteps == 64 and again._n_updates == model._n_updates > 0
    for (k, a), (k2, b) in zip(model.policy.state_dict().items(), again.policy.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(a, b)
    sa, sb = model.policy.optimizer.state_dict(), again.policy.optimizer.state_dict()
    assert all(torch.equal(sa["state"][i]["exp_avg_sq"], sb["state"][i]["exp_avg_sq"]) for i in sa["state"])
    assert again.n_steps == 32 and again.lr_schedule(0.5) == pytest.approx(model.lr_schedule(0.5))
    for obs, mask in _observations():
        assert torch.equal(_logits(model, obs, mask), _logits(again, obs, mask))
        a, _ = model.predict(obs, action_masks=mask, deterministic=True)
        b, _ = again.predict(obs, action_masks=mask, deterministic=True)
        assert a == b

    # The exported policy has the same weights without the optimiser state: it designs, it does not resume.
    shipped = export_policy(path, tmp_path / "x.policy.zip")
    assert zipfile.ZipFile(shipped).namelist() == ["policy.json", "weights.pt"]
    obs, mask = _observations(1)[0]
    assert torch.equal(_logits(load_model(shipped), obs, mask), _logits(model, obs, mask))
    with pytest.raises(PolicyFileError, match="no optimiser state"):
        load_model(shipped, training=True)


def _with_description(src: Path, dst: Path, **changes) -> Path:
    d = json.loads(zipfile.ZipFile(src).read("policy.json"))
    d.update(changes)
    return _rezip(src, dst, {"policy.json": json.dumps(d).encode()})


def test_a_policy_for_another_layout_is_refused_naming_both_versions(tmp_path, capsys):
    other = _with_description(SHIPPED, tmp_path / "v2.policy.zip", layout_version=LAYOUT_VERSION + 1)
    with pytest.raises(PolicyFileError) as e:
        load_model(other)
    message = str(e.value)
    assert f"layout v{LAYOUT_VERSION + 1} of moirs/Design-v0" in message and f"has layout v{LAYOUT_VERSION}" in message
    design = ["design", "--agent", "ppo", "--task", CASE, "--samples", "1", "--out", str(tmp_path / "d")]
    assert cli_main([*design, "--model", str(other)]) == 2
    assert f"layout v{LAYOUT_VERSION + 1}" in _one_error(capsys, "moirs-gym")

    # Same version, other shapes: the env changed without bumping LAYOUT_VERSION; refused all the same.
    d = json.loads(zipfile.ZipFile(SHIPPED).read("policy.json"))
    d["observation_space"]["design"]["shape"] = [140]
    grown = _rezip(SHIPPED, tmp_path / "grown.policy.zip", {"policy.json": json.dumps(d).encode()})
    with pytest.raises(PolicyFileError, match="observation_space .* differs from this env's"):
        load_model(grown)


def _bad_files(tmp_path: Path) -> dict[str, Path]:
    good = SHIPPED.read_bytes()
    files = {
        "text": tmp_path / "notes.policy.zip",
        "truncated": tmp_path / "half.policy.zip",
        "empty zip": tmp_path / "empty.policy.zip",
    }
    files["text"].write_text("not a policy\n")
    files["truncated"].write_bytes(good[: len(good) // 2])
    zipfile.ZipFile(files["empty zip"], "w").close()
    files["not json"] = _rezip(SHIPPED, tmp_path / "nojson.policy.zip", {"policy.json": b"{oops"})
    files["other format"] = _with_description(SHIPPED, tmp_path / "fmt.policy.zip", format="something-else")
    files["newer format"] = _with_description(SHIPPED, tmp_path / "new.policy.zip", format_version=99)
    files["bad config"] = _with_description(
        SHIPPED, tmp_path / "cfg.policy.zip", config={"ppo": {"tensorboard_log": "/tmp/x"}}
    )
    files["no weights"] = _rezip(SHIPPED, tmp_path / "nw.policy.zip", {"weights.pt": None})
    files["garbage weights"] = _rezip(SHIPPED, tmp_path / "gw.policy.zip", {"weights.pt": b"\x00" * 100})
    small = {k: v[:1] for k, v in torch.load(io.BytesIO(zipfile.ZipFile(SHIPPED).read("weights.pt"))).items()}
    buf = io.BytesIO()
    torch.save(small, buf)
    files["wrong shapes"] = _rezip(SHIPPED, tmp_path / "ws.policy.zip", {"weights.pt": buf.getvalue()})
    # A description that inflates past the bound (a zip bomb in small): refused before it is read.
    files["huge description"] = _rezip(
        SHIPPED, tmp_path / "big.policy.zip", {"policy.json": b" " * (policy_file.MAX_DESCRIPTION_BYTES + 1)}
    )
    return files


def test_damaged_and_foreign_policy_files_give_one_line_and_exit_2(tmp_path, capsys):
    for what, path in _bad_files(tmp_path).items():
        with pytest.raises(InputError):
            load_model(path)
        argv = ["design", "--agent", "ppo", "--model", str(path), "--task", CASE, "--samples", "1"]
        assert cli_main([*argv, "--no-verify", "--out", str(tmp_path / "d")]) == 2, what
        assert str(path) in _one_error(capsys, "moirs-gym"), what
    assert not (tmp_path / "d").exists()


def test_weights_that_would_run_code_are_refused_by_the_weights_only_reader(tmp_path):
    marker = tmp_path / "marker"
    buf = io.BytesIO()
    torch.save({"x": _Payload(f"open({str(marker)!r}, 'w').close()")}, buf)
    evil = _rezip(SHIPPED, tmp_path / "evil.policy.zip", {"weights.pt": buf.getvalue()})
    with pytest.raises(PolicyFileError, match="not a weights-only torch file"):
        load_model(evil)
    assert not marker.exists()


def test_resume_needs_a_checkpoint_made_with_the_same_config(trained, tmp_path, capsys):
    model, cfg = trained
    ckpt = save_model(model, tmp_path / "c.policy.zip", env_id="moirs/CaseIA-v0", config=cfg)
    config = tmp_path / "other.yaml"
    config.write_text(yaml.safe_dump({**cfg, "ppo": {**cfg["ppo"], "n_steps": 64}}))
    run = ["--env", "moirs/CaseIA-v0", "--timesteps", "128", "--n-envs", "1", "--seed", "5"]
    run += ["--out", str(tmp_path / "t")]
    assert train.main([*run, "--config", str(config), "--resume", str(ckpt)]) == 2
    assert "ppo.n_steps = 32" in _one_error(capsys, "train.py")
    # Other validation tasks or another seed would mix two runs in one eval.csv; how often it validates may change.
    config.write_text(yaml.safe_dump({**cfg, "eval": {**cfg["eval"], "n_tasks": 2}}))
    assert train.main([*run, "--config", str(config), "--resume", str(ckpt)]) == 2
    assert "eval.n_tasks = 1" in _one_error(capsys, "train.py")
    config.write_text(yaml.safe_dump({**cfg, "eval": {**cfg["eval"], "freq": 64}}))
    train.check_resume(ckpt, config, False, "moirs/CaseIA-v0", 128, 5)
    # A fixed task ignores num_tasks and split (one config serves every env); a drawn one does not.
    config.write_text(yaml.safe_dump({**cfg, "env": {**cfg.get("env", {}), "num_tasks": 7, "split": "test"}}))
    train.check_resume(ckpt, config, False, "moirs/CaseIA-v0", 128, 5)
    drawn = save_model(model, tmp_path / "d.policy.zip", env_id="moirs/Design-v0", config=cfg)
    with pytest.raises(train.UsageError, match="env.num_tasks = None"):
        train.check_resume(drawn, config, False, "moirs/Design-v0", 128, 5)
    assert train.main([*run[:-4], "--seed", "6", *run[-2:], "--config", str(config), "--resume", str(ckpt)]) == 2
    assert "was trained with --seed 5, not --seed 6" in _one_error(capsys, "train.py")
    assert train.main([*run, "--resume", str(SHIPPED)]) == 2  # an exported policy: no optimiser state
    assert "no optimiser state" in _one_error(capsys, "train.py")
    same = tmp_path / "same.yaml"
    same.write_text(yaml.safe_dump(cfg))
    assert train.main([*run, "--config", str(same), "--resume", str(ckpt), "--overwrite"]) == 2  # it would delete ckpt
    assert "--overwrite replaces a run and --resume continues it" in _one_error(capsys, "train.py") and ckpt.is_file()
    other_env = ["--env", "moirs/CaseIB-v0", *run[2:]]
    assert train.main([*other_env, "--config", str(same), "--resume", str(ckpt)]) == 2  # it would mix two envs
    assert "was trained on moirs/CaseIA-v0, not --env moirs/CaseIB-v0" in _one_error(capsys, "train.py")
    steps = model.num_timesteps
    reached = [*run[:2], "--timesteps", str(steps), *run[4:]]
    assert train.main([*reached, "--config", str(same), "--resume", str(ckpt)]) == 2  # nothing left to train
    assert f"has trained {steps} steps already, --timesteps {steps}" in _one_error(capsys, "train.py")
    assert not (tmp_path / "t").exists()


def test_bad_env_settings_in_the_config_are_one_line_before_any_work(tmp_path, capsys):
    """In the env processes they were a page of tracebacks ending in a lost connection."""
    base = yaml.safe_load((ROOT / "agents" / "configs" / "ppo.yaml").read_text())
    for env, text in [
        ({"foo": 3}, "unexpected keyword argument 'foo'"),
        ({"split": "val"}, "split must be one of"),
        ({"reward": {"sucess": 1.0}}, "reward: 'sucess' is not a reward weight"),
    ]:
        config = tmp_path / "bad.yaml"
        config.write_text(yaml.safe_dump({**base, "env": env}))
        run = ["--env", "moirs/Design-v0", "--timesteps", "64", "--config", str(config), "--out", str(tmp_path / "t")]
        assert train.main(run) == 2
        assert f"--config {config}: env: " in (err := _one_error(capsys, "train.py")) and text in err, err
    assert not (tmp_path / "t").exists()


def test_bad_eval_and_checkpoint_settings_in_the_config_are_one_line_before_any_work(tmp_path, capsys):
    """train.py alone reads these sections: eval.freq 0 was a ZeroDivisionError once the envs had started (--out
    written), eval.n_tasks 0 an IndexError; a misspelt section or key was ignored."""
    base = yaml.safe_load((ROOT / "agents" / "configs" / "ppo.yaml").read_text())
    bad = [
        ({"eval": {**base["eval"], "freq": 0}}, "eval.freq: expected an integer in 1..1000000000, got 0"),
        ({"checkpoint": {"freq": -5}}, "checkpoint.freq: expected an integer in 1..1000000000, got -5"),
        ({"eval": {**base["eval"], "n_tasks": 0}}, "eval.n_tasks: expected an integer in 1..10000, got 0"),
        ({"eval": {**base["eval"], "n_tasks": "100"}}, "eval.n_tasks: expected an integer in 1..10000, got '100'"),
        ({"eval": {**base["eval"], "n_tasks": None}}, "eval.n_tasks: expected an integer in 1..10000, got None"),
        ({"eval": {**base["eval"], "split": "val"}}, "eval.split: expected one of train, test, got 'val'"),
        ({"eval": {**base["eval"], "split": ["test"]}}, "eval.split: expected one of train, test, got ['test']"),
        ({"eval": {**base["eval"], "first": 995, "n_tasks": 10}}, "first 995 + n_tasks 10 is past the test split"),
        ({"eval": {**base["eval"], "frq": 5000}}, "eval.frq is not a setting; expected one of split, n_tasks"),
        ({"eval": [1]}, "eval: expected a mapping, got [1]"),
        ({"evaluation": {"freq": 5000}}, "'evaluation' is not a section; expected ppo, search, policy, env, eval"),
    ]
    for change, text in bad:
        config = tmp_path / "bad.yaml"
        config.write_text(yaml.safe_dump({**base, **change}))
        run = ["--env", "moirs/Design-v0", "--timesteps", "64", "--config", str(config), "--out", str(tmp_path / "t")]
        assert train.main(run) == 2
        assert f"--config {config}: " in (err := _one_error(capsys, "train.py")) and text in err, err
        assert not (tmp_path / "t").exists()


def test_a_config_is_read_as_strictly_as_a_task_file(tmp_path):
    """Nested aliases of a few hundred bytes under policy.net_arch took 22 GB of memory (the error message
    printed them expanded); a duplicate key kept the last value without a word; a huge file was read whole."""
    bad = [
        ("ppo: {}\npolicy: {net_arch: &a [8, 8]}\nsearch: {n_steps: 64}\nx: *a\n",
         "line 2: YAML anchors and aliases (& and *) are not allowed in a config"),
        ("ppo: {n_steps: 64, n_steps: 128}\n", "line 1: duplicate key 'n_steps'"),
        ("ppo: {}\n" + "#" * (1 << 20) + "\n", "larger than a config may be (1048576 bytes)"),
        ("ppo: {gamma: 0.9}\n\xff\n", "not a valid YAML config"),
    ]  # fmt: skip
    for text, message in bad:
        config = tmp_path / "bad.yaml"
        config.write_bytes(text.encode("latin-1"))
        with pytest.raises(InputError, match=re.escape(message)):
            load_config(config)
    config.write_text("ppo: {learning_rate: 1e-3}\n")  # YAML 1.2, as task files: a number (1.1: the string '1e-3')
    assert load_config(config)["ppo"]["learning_rate"] == 0.001


def test_config_settings_are_checked_by_name():
    assert check_config(load_config(), "x")["ppo"]["n_steps"] == 256
    bad = [
        ({"ppo": {"tensorboard_log": "/tmp"}}, "ppo.tensorboard_log is not a setting"),
        ({"ppo": {"n_steps": 0}}, "ppo.n_steps"),
        ({"ppo": {"gamma": "1"}}, "ppo.gamma"),
        ({"ppo": {}, "search": {"device": "cuda"}}, "search.device"),
        ({"ppo": {}, "policy": {"net_arch": [128, 10**6]}}, "policy.net_arch"),
        ({"ppo": {}, "policy": {"activation": "os.system"}}, "policy.activation"),
        ({"ppo": {"learning_rate": {"initial": "a", "final": 0}}}, "ppo.learning_rate"),
        # Out of range, they trained without a word (SB3 checks none), and a huge integer was a TypeError.
        ({"ppo": {"gamma": 2.0}}, r"ppo.gamma: expected a number in \[0, 1\], got 2.0"),
        ({"ppo": {"gae_lambda": -0.1}}, r"ppo.gae_lambda: expected a number in \[0, 1\], got -0.1"),
        ({"ppo": {"clip_range": -1}}, "ppo.clip_range: expected a number > 0, got -1"),
        ({"ppo": {"max_grad_norm": 0}}, "ppo.max_grad_norm: expected a number > 0, got 0"),
        ({"ppo": {"target_kl": 0.0}}, "ppo.target_kl: expected a number > 0, got 0.0"),
        ({"ppo": {"ent_coef": -5}}, "ppo.ent_coef: expected a number >= 0, got -5"),
        ({"ppo": {}, "search": {"objective_weight": -1.0}}, "search.objective_weight: expected a number >= 0"),
        ({"ppo": {"gamma": 10**400}}, "ppo.gamma: expected a number, got 1000"),
        ({"ppo": {"learning_rate": 10**400}}, "ppo.learning_rate: expected a positive number"),
        ({"ppo": {"learning_rate": {"initial": 10**400, "final": 0}}}, "initial and final should be numbers >= 0"),
        ({"ppo": {}, "pretrain": {1: 2, "x": 3}}, "pretrain.1 is not a setting"),  # sorted int and str: TypeError
        ({"ppo": {"learning_rate": {"initial": 0.1, 2: 0}}}, r"got keys \[2, 'initial'\]"),  # as well
        # A key an error line should not print whole: cut, as train.py's eval and checkpoint keys are.
        ({"ppo": {"x" * 5000: 1}}, r"ppo\.'x+\.\.\.x+' is not a setting"),
        ({"ppo": {}, "pretrain": {"y" * 5000: 1}}, r"pretrain\.'y+\.\.\.y+' is not a setting"),
    ]
    for config, message in bad:
        with pytest.raises(ValueError, match=message):
            check_config(config, "cfg.yaml")


def test_export_policy_reads_its_record_as_configs_are_read(tmp_path):
    """export_policy's record= (a run's config.yaml) was read with yaml.safe_load: aliases and all, so a few
    hundred bytes of nested aliases could take gigabytes; now as a config is read, bounded and alias-free."""
    from sb3_contrib import MaskablePPO

    path = tmp_path / "run.zip"
    MaskablePPO("MultiInputPolicy", DesignEnv(task=CASE), n_steps=8, batch_size=8, device="cpu").save(path)
    record = tmp_path / "config.yaml"
    record.write_text("args: &a {env: moirs/CaseIA-v0, timesteps: 8}\nconfig: {ppo: *a}\n")
    with pytest.raises(InputError, match=f"{re.escape(str(record))}: not a valid YAML config: line 1: YAML anchors"):
        export_policy(path, tmp_path / "x.policy.zip", trust_model=True, record=record)
    assert not (tmp_path / "x.policy.zip").exists()
