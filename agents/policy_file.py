"""Policy files that hold only data: a JSON description and weights-only tensors, in one zip.

A stable-baselines3 zip (``model.save``) pickles Python objects (schedules, spaces, ...), so loading
it runs whatever code the file names. A moirs-gym policy file (``*.policy.zip``, docs/ppo.md) cannot:

- ``policy.json``: what the policy is and how to rebuild it (:func:`moirs_gym.agents.ppo.load_model` does):
  ``format``, ``format_version``, ``algorithm``, ``policy_class``, ``env_id`` (trained on),
  ``layout_version`` (:data:`moirs_gym.env.LAYOUT_VERSION`), ``library`` (the module library's
  :func:`moirs_gym.library.fingerprint`; files without it, the shipped ones, were made for the shipped
  library), ``observation_space`` (per key: shape, dtype, low, high), ``action_space`` (``n``),
  ``policy_kwargs`` (``net_arch``, ``activation``),
  ``config`` (the training config), ``num_timesteps``, ``versions`` and, in checkpoints, ``training``
  (``n_updates`` and, since it is recorded, the run's ``seed``);
- ``weights.pt``: the policy's ``state_dict``, written by ``torch.save`` and read back with
  ``torch.load(weights_only=True)``, which rebuilds only tensors and plain containers;
- ``optimizer.pt`` (checkpoints only): the optimiser's ``state_dict``, so a resume continues it (the
  random state is not saved: a resumed run is not bit-identical to an uninterrupted one).

Entries are read by name into memory (nothing is extracted to disk) and every size is checked
before it is read, so a crafted zip can neither write files nor inflate to fill the memory.
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from moirs_gym.errors import InputError
from moirs_gym.files import write_atomic
from moirs_gym.library import Library, differences, fingerprint, recorded_fingerprint

FORMAT = "moirs-gym-policy"
FORMAT_VERSION = 1
SUFFIX = ".policy.zip"
DESCRIPTION, WEIGHTS, OPTIMIZER = "policy.json", "weights.pt", "optimizer.pt"
ALGORITHM, POLICY_CLASS = "MaskablePPO", "MultiInputPolicy"
MAX_FILE_BYTES = 1 << 28  # the shipped policy is 2.8 MB, a checkpoint of it about 9 MB
MAX_DESCRIPTION_BYTES = 1 << 20
MAX_TENSOR_BYTES = 1 << 28  # unpacked, per entry
_SB3_ENTRIES = {"data", "policy.pth"}  # what every stable-baselines3 model.save zip holds
_DATE = (1980, 1, 1, 0, 0, 0)  # fixed entry times: the same policy gives the same bytes


class PolicyFileError(InputError):
    """A policy file that cannot be read safely, or was made for another environment layout."""


@dataclass(frozen=True)
class PolicyFile:
    """A read policy file: its description, the policy's state_dict and (checkpoints) the optimiser's."""

    path: Path
    description: dict[str, Any]
    weights: dict[str, Any]
    optimizer: dict[str, Any] | None


def space_layout(observation_space: Any, action_space: Any) -> dict[str, Any]:
    """The JSON summary of a Dict-of-Box observation space and a Discrete action space."""
    from gymnasium import spaces

    if not isinstance(observation_space, spaces.Dict) or not isinstance(action_space, spaces.Discrete):
        raise PolicyFileError(
            f"a policy file holds a Dict observation and a Discrete action space, not {observation_space} "
            f"and {action_space}"
        )
    obs = {}
    for key, box in observation_space.spaces.items():
        if not isinstance(box, spaces.Box):
            raise PolicyFileError(f"observation key {key!r} is {box}, not a Box")
        low, high = box.low.min(), box.high.max()
        obs[key] = {"shape": list(box.shape), "dtype": str(box.dtype), "low": float(low), "high": float(high)}
    return {"observation_space": obs, "action_space": {"n": int(action_space.n)}}


def _sb3_refusal(path: Path) -> PolicyFileError:
    return PolicyFileError(
        f"policy file {path} is a stable-baselines3 zip: loading it unpickles its entries, which runs any code "
        "they hold; pass --trust-model only for a file whose source you trust (or convert it once with "
        "moirs_gym.agents.ppo.export_policy)"
    )


def kind(path: str | Path) -> str:
    """``"policy"`` for a moirs-gym policy file, ``"sb3"`` for a stable-baselines3 zip; else an error.

    Reads only the zip's directory: telling the two apart runs nothing.
    """
    path = Path(path)
    with _open_zip(path) as zf:
        return _kind(zf, path)


def _kind(zf: zipfile.ZipFile, path: Path) -> str:
    names = set(zf.namelist())
    if DESCRIPTION in names:
        return "policy"
    if names >= _SB3_ENTRIES:
        return "sb3"
    raise PolicyFileError(f"policy file {path}: not a moirs-gym policy file (no {DESCRIPTION} in the zip)")


def check_safe(path: str | Path, trust_model: bool = False) -> str:
    """:func:`kind` of ``path``, refusing a stable-baselines3 zip unless ``trust_model``."""
    found = kind(path)
    if found == "sb3" and not trust_model:
        raise _sb3_refusal(Path(path))
    return found


def _open_zip(path: Path) -> zipfile.ZipFile:
    if not path.is_file():
        raise PolicyFileError(f"no policy file {path}")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise PolicyFileError(f"policy file {path}: {size} bytes, more than a policy file may have ({MAX_FILE_BYTES})")
    if not zipfile.is_zipfile(path):
        raise PolicyFileError(f"policy file {path}: not a zip archive (truncated, or another kind of file)")
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, EOFError) as e:
        raise PolicyFileError(f"policy file {path}: damaged zip ({e})") from None


def _entry(zf: zipfile.ZipFile, name: str, limit: int, path: Path) -> bytes:
    """The bytes of entry ``name``, at most ``limit`` of them (the declared size is checked first)."""
    try:
        info = zf.getinfo(name)
    except KeyError:
        raise PolicyFileError(f"policy file {path}: no {name} in it") from None
    if info.file_size > limit:
        raise PolicyFileError(f"policy file {path}: {name} unpacks to {info.file_size} bytes, more than {limit}")
    try:
        with zf.open(info) as f:
            data = f.read(limit + 1)  # zipfile stops at the declared size and checks the CRC there
    except (zipfile.BadZipFile, EOFError, zlib.error, NotImplementedError, RuntimeError) as e:
        raise PolicyFileError(f"policy file {path}: damaged entry {name} ({e})") from None
    if len(data) > limit:
        raise PolicyFileError(f"policy file {path}: {name} unpacks to more than {limit} bytes")
    return data


def _tensors(data: bytes, name: str, path: Path) -> Any:
    import torch

    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise PolicyFileError(f"policy file {path}: {name} is not a weights-only torch file ({first})") from None


def _check_description(d: Any, path: Path) -> dict[str, Any]:
    """The description's fields the loader relies on, with their types; a newer format is refused."""
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise PolicyFileError(f"policy file {path}: {DESCRIPTION} is not a {FORMAT} description")
    version = d.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= FORMAT_VERSION:
        raise PolicyFileError(
            f"policy file {path}: format version {version!r}; this moirs-gym reads versions 1 to {FORMAT_VERSION}"
        )
    if d.get("algorithm") != ALGORITHM or d.get("policy_class") != POLICY_CLASS:
        raise PolicyFileError(
            f"policy file {path}: a {d.get('algorithm')} {d.get('policy_class')}; moirs-gym loads "
            f"{ALGORITHM} {POLICY_CLASS} policies"
        )
    types = {
        "env_id": str,
        "layout_version": int,
        "observation_space": dict,
        "action_space": dict,
        "policy_kwargs": dict,
        "config": dict,
        "num_timesteps": int,
    }
    for key, t in types.items():
        if not isinstance(d.get(key), t) or isinstance(d.get(key), bool):
            raise PolicyFileError(f"policy file {path}: {DESCRIPTION} field {key!r} should be a {t.__name__}")
    if recorded_fingerprint(d) is None:
        raise PolicyFileError(f"policy file {path}: {DESCRIPTION} field 'library' should map library parts to hashes")
    training = d.get("training")
    if training is not None and not (isinstance(training, dict) and isinstance(training.get("n_updates"), int)):
        raise PolicyFileError(f"policy file {path}: {DESCRIPTION} field 'training' should hold n_updates")
    if training is not None and not isinstance(training.get("seed", 0), int):
        raise PolicyFileError(f"policy file {path}: {DESCRIPTION} field 'training' holds a seed that is no integer")
    return d


def read_description(path: str | Path) -> dict[str, Any]:
    """The checked ``policy.json`` of a policy file (no tensors are read)."""
    path = Path(path)
    with _open_zip(path) as zf:
        return _description(zf, path)


def _description(zf: zipfile.ZipFile, path: Path) -> dict[str, Any]:
    raw = _entry(zf, DESCRIPTION, MAX_DESCRIPTION_BYTES, path)
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PolicyFileError(f"policy file {path}: {DESCRIPTION} is not JSON ({e})") from None
    return _check_description(d, path)


def read(path: str | Path, optimizer: bool = False) -> PolicyFile:
    """Read a policy file: description, weights and, if ``optimizer`` and present, the optimiser state."""
    path = Path(path)
    with _open_zip(path) as zf:
        if _kind(zf, path) == "sb3":
            raise _sb3_refusal(path)
        description = _description(zf, path)
        weights = _tensors(_entry(zf, WEIGHTS, MAX_TENSOR_BYTES, path), WEIGHTS, path)
        has_optimizer = OPTIMIZER in zf.namelist()
        if has_optimizer != (description.get("training") is not None):
            raise PolicyFileError(f"policy file {path}: {OPTIMIZER} and the description's 'training' disagree")
        opt = (
            _tensors(_entry(zf, OPTIMIZER, MAX_TENSOR_BYTES, path), OPTIMIZER, path)
            if optimizer and has_optimizer
            else None
        )
    import torch

    if not isinstance(weights, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in weights.items()
    ):
        raise PolicyFileError(f"policy file {path}: {WEIGHTS} is not a state_dict (names to tensors)")
    if opt is not None and not (isinstance(opt, dict) and {"state", "param_groups"} <= set(opt)):
        raise PolicyFileError(f"policy file {path}: {OPTIMIZER} is not an optimiser state_dict")
    return PolicyFile(path, description, weights, opt)


def check_layout(
    path: str | Path,
    description: dict[str, Any],
    observation_space: Any,
    action_space: Any,
    library: Library | None = None,
) -> None:
    """Refuse a policy made for another observation/action layout than the env's (both versions named),
    or for another module library than ``library`` (default: the shipped one; the parts that differ named)."""
    from moirs_gym import __version__
    from moirs_gym.env import LAYOUT_VERSION

    made = description["layout_version"]
    if made != LAYOUT_VERSION:
        raise PolicyFileError(
            f"policy file {path}: made for observation layout v{made} of {description['env_id']}, "
            f"this env (moirs-gym {__version__}) has layout v{LAYOUT_VERSION}"
        )
    # Before the spaces: a library of as many twists or links has the same spaces, each slot meaning another part.
    differ = differences(recorded_fingerprint(description), fingerprint(library))
    if differ:
        raise PolicyFileError(f"policy file {path}: made for another module library than this one ({differ})")
    here = space_layout(observation_space, action_space)
    for part in ("observation_space", "action_space"):
        if description[part] != here[part]:
            raise PolicyFileError(
                f"policy file {path}: its {part} {json.dumps(description[part])[:200]} differs from this env's "
                f"{json.dumps(here[part])[:200]}, though both are layout v{LAYOUT_VERSION}"
            )


def write(path: str | Path, description: dict[str, Any], weights: dict, optimizer: dict | None = None) -> Path:
    """Write a policy file atomically; the same description and tensors always give the same bytes."""
    import torch

    def saved(obj: Any) -> bytes:
        buf = io.BytesIO()
        torch.save(obj, buf)
        return buf.getvalue()

    entries = [(DESCRIPTION, (json.dumps(description, indent=1) + "\n").encode()), (WEIGHTS, saved(weights))]
    if optimizer is not None:
        entries.append((OPTIMIZER, saved(optimizer)))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in entries:
            info = zipfile.ZipInfo(name, date_time=_DATE)
            info.external_attr = 0o644 << 16
            zf.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED)
    return write_atomic(path, buf.getvalue())
