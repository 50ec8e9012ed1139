"""Model folders a user was handed cannot hang us, exhaust memory or load wrong weights: regular
files only and of bounded size, JSON of bounded depth, the architecture capped before anything is
allocated, and every tensor's dtype and shape checked against the settings before the network is
built. Both formats: the SB3 backend's and the RLlib backend's (which needs no Ray to load)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import struct
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import safetensors.torch
import torch

import tracking_env
from baselines.policies import make_policy
from tracking_env.config import make_config
from training import model_format
from training.model_format import ModelFormatError, load_policy, save_policy
from training.model_limits import MAX_LAYERS, MAX_PARAMETERS, MAX_SETTINGS_BYTES, MAX_WEIGHTS_BYTES
from training.rllib_format import RLlibFormatError, load_network, save_network
from training.rllib_net import MaskedActorCritic
from training.train import Hyperparameters, make_model, make_vec_env

CONFIG = make_config("fig9", duration_s=40.0)
#: Seconds within which a refusal must come (the old loaders waited forever or for minutes).
PROMPT_S = 30.0


@pytest.fixture(scope="module")
def sb3_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env = make_vec_env([CONFIG], n_copies=1)
    model = make_model("maskable_ppo", env, 2, Hyperparameters(n_steps=32, batch_size=32, n_epochs=1))
    env.close()
    return save_policy(model.policy, tmp_path_factory.mktemp("sb3") / "model")


@pytest.fixture(scope="module")
def rllib_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env = tracking_env.parallel_env(config=CONFIG, observation="dict")
    agent = env.possible_agents[0]
    space = env.observation_space(agent)
    net = MaskedActorCritic(space["map"].shape, space["vector"].shape[0], env.action_space(agent).n)
    spaces = {
        "observation_space": model_format.describe_space(space),
        "action_space": model_format.describe_space(env.action_space(agent)),
    }
    return save_network(net, tmp_path_factory.mktemp("rllib") / "model", spaces, {"torch": torch.__version__})


def copy_model(model: Path, to: Path) -> Path:
    to.mkdir()
    for name in ("policy.json", "policy.safetensors"):
        (to / name).write_bytes((model / name).read_bytes())
    return to


def edit(directory: Path, change: Callable[[dict[str, Any]], None]) -> None:
    settings = json.loads((directory / "policy.json").read_text())
    change(settings)
    (directory / "policy.json").write_text(json.dumps(settings))


def rewrite_weights(directory: Path, change: Callable[[dict[str, torch.Tensor]], None]) -> None:
    """Change the weights, then record their new SHA-256, as a careful forger would."""
    weights = directory / "policy.safetensors"
    tensors = safetensors.torch.load_file(str(weights))
    change(tensors)
    safetensors.torch.save_file(tensors, str(weights))
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    edit(directory, lambda s: s["weights"].update(sha256=digest))


def promptly(call: Callable[[], Any]) -> BaseException | None:
    """What ``call`` raised (None when it returned), failing the test if it takes longer than
    :data:`PROMPT_S` (it is left running in a daemon thread)."""
    outcome: list[BaseException | None] = []

    def run() -> None:
        try:
            call()
            outcome.append(None)
        except BaseException as err:
            outcome.append(err)

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(PROMPT_S)
    assert outcome, f"still running after {PROMPT_S:.0f} s"
    return outcome[0]


LOADERS = {"sb3": (load_policy, ModelFormatError), "rllib": (load_network, RLlibFormatError)}


@pytest.fixture(params=sorted(LOADERS))
def model(request: pytest.FixtureRequest, sb3_model: Path, rllib_model: Path, tmp_path: Path) -> tuple:
    """A copy of a saved model of each format, its loader and its error class."""
    source = sb3_model if request.param == "sb3" else rllib_model
    return (copy_model(source, tmp_path / "model"), *LOADERS[request.param], request.param)


# --------------------------------------------------------------------------- 4: the weights' dtype and shape


@pytest.mark.parametrize("dtype", [torch.int32, torch.float64, torch.float16])
def test_a_tensor_of_another_dtype_is_refused_though_its_checksum_matches(model: tuple, dtype: Any) -> None:
    directory, load, error, _ = model

    def retype(tensors: dict[str, torch.Tensor]) -> None:
        name = sorted(n for n in tensors if n.endswith("bias"))[0]
        tensors[name] = torch.full_like(tensors[name], 1000, dtype=dtype)

    rewrite_weights(directory, retype)
    short = {torch.int32: "I32", torch.float64: "F64", torch.float16: "F16"}[dtype]
    with pytest.raises(
        error, match=rf"tensor '.*bias' is {short} of shape \[\d+\], the settings imply F32 of"
    ):
        load(directory)


def test_a_tensor_of_another_shape_or_name_is_refused(model: tuple) -> None:
    directory, load, error, _ = model

    def reshape(tensors: dict[str, torch.Tensor]) -> None:
        name = sorted(n for n in tensors if n.endswith("bias"))[0]
        tensors[name] = torch.zeros(tensors[name].numel() + 1)
        tensors["backdoor.weight"] = torch.zeros(3)

    rewrite_weights(directory, reshape)
    with pytest.raises(error, match=r"tensor 'backdoor.weight', which the network of the settings has not"):
        load(directory)
    rewrite_weights(directory, lambda tensors: tensors.pop("backdoor.weight"))
    with pytest.raises(
        error, match=r"tensor '.*bias' is F32 of shape \[\d+\], the settings imply F32 of shape"
    ):
        load(directory)


def test_a_missing_tensor_is_refused(model: tuple) -> None:
    directory, load, error, _ = model
    rewrite_weights(directory, lambda tensors: tensors.pop(sorted(tensors)[-1]))
    with pytest.raises(error, match=r"lacks the tensor"):
        load(directory)


def test_an_untouched_model_still_loads_bit_for_bit(model: tuple) -> None:
    directory, load, _, _ = model
    loaded = load(directory)[0]
    stored = safetensors.torch.load_file(str(directory / "policy.safetensors"))
    state = loaded.state_dict()
    assert stored and all(torch.equal(state[name], tensor) for name, tensor in stored.items())


# --------------------------------------------------------------------------- 5: what policy.json may be


def make_fifo(path: Path) -> None:
    path.unlink(missing_ok=True)
    os.mkfifo(path)


@pytest.mark.parametrize("name", ["policy.json", "policy.safetensors"])
@pytest.mark.parametrize("kind", ["fifo", "link to /dev/zero", "folder"])
def test_a_file_that_is_not_regular_is_refused_at_once(model: tuple, name: str, kind: str) -> None:
    directory, load, _, _ = model
    path = directory / name
    path.unlink()
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "folder":
        path.mkdir()
    else:
        path.symlink_to("/dev/zero")
    err = promptly(lambda: load(directory))
    assert isinstance(err, ValueError), repr(err)
    assert f"{path} is not a regular file" in str(err) and "only regular files are read" in str(err)


def test_a_policy_json_over_its_size_cap_is_refused_unread(model: tuple) -> None:
    directory, load, error, _ = model
    path = directory / "policy.json"
    with path.open("r+b") as handle:
        handle.truncate(MAX_SETTINGS_BYTES + 1)  # sparse: nothing to read but zeros
    with pytest.raises(error, match=rf"is {MAX_SETTINGS_BYTES + 1:,} bytes, more than the"):
        load(directory)


def test_weights_over_their_size_cap_are_refused_unread(model: tuple) -> None:
    directory, load, error, _ = model
    with (directory / "policy.safetensors").open("r+b") as handle:
        handle.truncate(MAX_WEIGHTS_BYTES + 1)
    with pytest.raises(
        error, match=r"policy.safetensors is [\d,]+ bytes, more than the [\d,]+ a model's weights"
    ):
        load(directory)


def test_the_evaluation_refuses_a_fifo_model_at_once(sb3_model: Path, tmp_path: Path) -> None:
    """``--policy learned:DIR`` first reads policy.json to tell the formats apart: that read is
    bounded too."""
    directory = copy_model(sb3_model, tmp_path / "model")
    make_fifo(directory / "policy.json")
    env = tracking_env.parallel_env(config=CONFIG)
    err = promptly(lambda: make_policy(f"learned:{directory}", env))
    assert isinstance(err, ValueError) and "is not a regular file" in str(err), repr(err)


# --------------------------------------------------------------------------- 6: the architecture's caps


def test_an_sb3_net_arch_of_too_many_layers_is_refused_before_building(
    sb3_model: Path, tmp_path: Path
) -> None:
    directory = copy_model(sb3_model, tmp_path / "model")
    edit(directory, lambda s: s["policy"].update(net_arch={"pi": [4096] * 400, "vf": [4096] * 400}))
    err = promptly(lambda: load_policy(directory))
    assert isinstance(err, ModelFormatError)
    assert f"at most {MAX_LAYERS} layers" in str(err) and "net_arch" in str(err)


def test_an_sb3_network_over_the_parameter_cap_is_refused_before_allocating(
    sb3_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    directory = copy_model(sb3_model, tmp_path / "model")
    # Within the layer and width caps, but 16 layers of 4096 units: about 270 million parameters.
    edit(
        directory,
        lambda s: s["policy"].update(net_arch={"pi": [4096] * MAX_LAYERS, "vf": [4096] * MAX_LAYERS}),
    )
    built: list[str] = []
    real = torch.nn.Linear.__init__

    def spy(self: Any, *args: Any, **kwargs: Any) -> None:
        built.append(str(kwargs.get("device") or torch.get_default_device()))
        real(self, *args, **kwargs)

    monkeypatch.setattr(torch.nn.Linear, "__init__", spy)
    err = promptly(lambda: load_policy(directory))
    assert isinstance(err, ModelFormatError), repr(err)
    assert re.search(
        rf"would have 5\d\d,\d{{3}},\d{{3}} parameters, more than the {MAX_PARAMETERS:,}", str(err)
    )
    assert built and set(built) == {"meta"}  # counted on torch's meta device: nothing allocated


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda n: n.update(map_shape=[4096, 4096, 4096]),
            r"map_shape \[4096, 4096, 4096\] has 68,719,476,736",
        ),
        (
            lambda n: n.update(map_shape=[8, 49, 10**9]),
            r"map_shape: 1000000000 must be an integer in \[1, 4096\]",
        ),
        (lambda n: n.update(hidden=[4096] * 8, extractor={"cnn_dim": 4096}), r"would have [\d,]+ parameters"),
        (lambda n: n.update(hidden=[64] * 100), r"network.hidden .* must list 1 to 16 layer widths"),
    ],
)
def test_an_rllib_network_beyond_its_caps_is_refused_before_allocating(
    rllib_model: Path, tmp_path: Path, change: Callable[[dict], None], message: str
) -> None:
    directory = copy_model(rllib_model, tmp_path / "model")
    edit(directory, lambda s: change(s["network"]))
    err = promptly(lambda: load_network(directory))
    assert isinstance(err, RLlibFormatError), repr(err)
    assert re.search(message, str(err)), str(err)


# --------------------------------------------------------------------------- 7: deep nesting


@pytest.mark.parametrize("depth", [100_000, 200])
def test_deeply_nested_json_is_refused_with_a_clear_error(model: tuple, depth: int) -> None:
    directory, load, error, _ = model
    (directory / "policy.json").write_text("[" * depth + "]" * depth)
    with pytest.raises(error, match=r"nests deeper than \d+ levels"):
        load(directory)


def test_a_safetensors_header_that_is_not_what_it_says_is_refused(model: tuple) -> None:
    directory, load, error, _ = model
    weights = directory / "policy.safetensors"
    for header in (b"[" * 5000 + b"]" * 5000, b"{not json", b"x" * 10):
        data = struct.pack("<Q", len(header)) + header
        weights.write_bytes(data)
        digest = hashlib.sha256(data).hexdigest()
        edit(directory, lambda s, digest=digest: s["weights"].update(sha256=digest))
        with pytest.raises(error, match=r"is not a safetensors file"):
            load(directory)


def test_the_reliability_page_states_the_limits_in_force() -> None:
    from tracking_env.safe_files import MAX_JSON_DEPTH
    from training.model_limits import MAX_HEADER_BYTES, MAX_SPACE_ENTRIES, MAX_WIDTH

    page = (Path(__file__).resolve().parents[2] / "docs" / "reliability.md").read_text()
    section = page.split("## Model-file limits")[1].split("\n## ")[0]
    rows = dict(re.findall(r"^\| (.+?) \| (.+?) \|$", section, re.MULTILINE))
    assert rows == {
        "limit": "value",
        "size of `policy.json`": f"{MAX_SETTINGS_BYTES >> 20} MiB",
        "nesting of `policy.json`": f"{MAX_JSON_DEPTH} levels",
        "width of a hidden layer; a map side or channel count (RLlib)": f"{MAX_WIDTH:,}",
        "hidden layers of each head": f"{MAX_LAYERS}",
        "entries of one observation `Box` (the map)": f"{MAX_SPACE_ENTRIES:,}",
        "parameters of the network": f"{MAX_PARAMETERS:,}",
        "safetensors header": f"{MAX_HEADER_BYTES >> 20} MiB",
        "size of `policy.safetensors`": f"{MAX_WEIGHTS_BYTES:,} bytes",
        "---": "---",
    }
