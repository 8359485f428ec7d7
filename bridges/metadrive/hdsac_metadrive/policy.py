"""The onboard actor's policy: what hdsac's Rust actor computes (`online/src/actor.rs`, the
algorithm's `act_into` in `train/src/hdsac.rs`/`baselines.rs`, the network of `train/src/nn.rs`,
the head of `train/src/dist.rs`), in numpy, from the safetensors bytes hdsac publishes.

- Weights: an *initial-policy file* (`hdsac policy init`, or `<out>/workers/initial-policy.
  safetensors` of a session with `--actor onboard`): the tensors `policy.<l>.weight` `[out, in]`
  and `policy.<l>.bias` `[out]`, l = 0..L-1, f32, and in the safetensors `__metadata__`
  `format = "hdsac-policy/1"`, `obs_dim`, `action_dim` and `policy`, a JSON object with the
  hidden layers' `activation` (`gelu`: tanh form, `relu`) and the `head`:
  - `tanh_gaussian` (H-DSAC, DSAC, SAC, CQL, BC, HG-DAgger, IWR): the output is
    `[mean(A), log_std(A)]`, log_std clamped to `[log_std_min, log_std_max]`; deterministic
    `tanh(mean)`, stochastic `tanh(mean + exp(log_std) * eps)`;
  - `tanh` (PVP): deterministic `tanh(u)`, stochastic `clip(tanh(u) + exploration_noise * eps,
    -1, 1)`;
  with eps standard normal. Layers are `x W^T + b`, the activation between them, the last linear.
  A policy that standardises its observations (H-DSAC's `normalize_obs`) also has
  `policy.obs_shift` and `policy.obs_scale` `[obs_dim]`: the network's input is then
  `(obs - obs_shift) * obs_scale`.
  A policy that pools its lidar (H-DSAC's `obs_pool_tail`) has `"obs_pool": {"tail": T,
  "width": W}` in `policy`: before anything else, the last T observation values are replaced by
  the minimum of each run of W (the last run shorter if W does not divide T); the network and
  `obs_shift`/`obs_scale` then take the pooled size.
- Updates: the `safetensors` of a PolicyUpdate (tensors only). As the Rust actor: only versions
  newer than the one in use; every tensor must be one of the policy's, of the same shape and f32,
  or the whole update is refused and the weights in use stay.

The safetensors format (8-byte little-endian header length, a JSON header, the raw data) is read
here with numpy alone, with the checks of the `safetensors` crate that hdsac reads it with
(offsets inside the data, contiguous, the data fully covered, sizes matching shapes).
"""

from __future__ import annotations

import json
import math
import re
import struct
from typing import Dict, List, Optional, Tuple

import numpy as np

FORMAT = "hdsac-policy/1"
HEADS = ("tanh_gaussian", "tanh")
ACTIVATIONS = ("gelu", "relu")
_LAYER = re.compile(r"^policy\.(\d+)\.(weight|bias)$")
_OBS_MAP = ("policy.obs_shift", "policy.obs_scale")
#: GELU's tanh form (nn.rs): 0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3))).
_GELU_K = np.float32(0.7978846)
_GELU_C = np.float32(0.044715)
_HALF = np.float32(0.5)
_ONE = np.float32(1.0)


class PolicyError(ValueError):
    """Bytes that are not a policy (or not an update of this one)."""


# ---------------------------------------------------------------------------------------------
# safetensors


def read_safetensors(data: bytes) -> Tuple[Dict[str, np.ndarray], Dict[str, str]]:
    """(tensors by name as float32 arrays, metadata) of safetensors `data`; PolicyError when the
    bytes are malformed or a tensor is not F32 (hdsac writes and reads only F32)."""
    data = bytes(data)
    if len(data) < 8:
        raise PolicyError("safetensors: shorter than its 8-byte header length")
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8:
        raise PolicyError(f"safetensors: header of {n} bytes in a file of {len(data)}")
    try:
        header = json.loads(data[8 : 8 + n].decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise PolicyError(f"safetensors: header is not JSON: {e}") from None
    if not isinstance(header, dict):
        raise PolicyError("safetensors: header is not a JSON object")
    meta = header.pop("__metadata__", None) or {}
    if not isinstance(meta, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items()):
        raise PolicyError("safetensors: __metadata__ is not an object of strings")
    body = memoryview(data)[8 + n :]
    spans = []
    for name, t in header.items():
        if not isinstance(t, dict) or set(t) != {"dtype", "shape", "data_offsets"}:
            raise PolicyError(f"safetensors: tensor {name!r} is not described by dtype, shape, data_offsets")
        shape, offs = t["shape"], t["data_offsets"]
        if not (isinstance(shape, list) and all(isinstance(d, int) and d >= 0 for d in shape)):
            raise PolicyError(f"safetensors: tensor {name!r} has shape {shape!r}")
        if not (isinstance(offs, list) and len(offs) == 2 and all(isinstance(o, int) for o in offs)):
            raise PolicyError(f"safetensors: tensor {name!r} has data_offsets {offs!r}")
        if t["dtype"] != "F32":
            raise PolicyError(f"tensor {name} has dtype {t['dtype']}, expected F32")
        begin, end = offs
        if not 0 <= begin <= end or end - begin != 4 * math.prod(shape):
            raise PolicyError(f"safetensors: tensor {name!r} has {end - begin} bytes for shape {shape}")
        spans.append((begin, end, name, shape))
    spans.sort()
    at = 0
    for begin, end, name, _ in spans:
        if begin != at:
            raise PolicyError(f"safetensors: tensor {name!r} does not start where the previous ends")
        at = end
    if at != len(body):
        raise PolicyError(f"safetensors: the tensors cover {at} of {len(body)} data bytes")
    tensors = {
        name: np.frombuffer(body[begin:end], dtype="<f4").astype(np.float32).reshape(shape)
        for begin, end, name, shape in spans
    }
    return tensors, meta


def write_safetensors(tensors: Dict[str, np.ndarray], metadata: Optional[Dict[str, str]] = None) -> bytes:
    """safetensors bytes of float32 `tensors` (for tests and benchmarks; hdsac writes the real
    ones)."""
    header: Dict[str, object] = {}
    if metadata:
        header["__metadata__"] = dict(metadata)
    chunks, at = [], 0
    for name in sorted(tensors):
        a = np.ascontiguousarray(tensors[name], dtype="<f4")
        raw = a.tobytes()
        header[name] = dict(dtype="F32", shape=list(a.shape), data_offsets=[at, at + len(raw)])
        chunks.append(raw)
        at += len(raw)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    return struct.pack("<Q", len(h)) + h + b"".join(chunks)


# ---------------------------------------------------------------------------------------------
# The policy


def _obs_map(tensors: Dict[str, np.ndarray]) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """`(policy.obs_shift, policy.obs_scale)`, both or neither; PolicyError otherwise."""
    present = [n for n in _OBS_MAP if n in tensors]
    if not present:
        return None
    if len(present) == 1:
        raise PolicyError(f"{present[0]} without {_OBS_MAP[1 - _OBS_MAP.index(present[0])]}")
    shift, scale = tensors[_OBS_MAP[0]], tensors[_OBS_MAP[1]]
    if shift.ndim != 1 or shift.shape != scale.shape:
        raise PolicyError(f"policy.obs_shift {list(shift.shape)} and policy.obs_scale {list(scale.shape)} do not fit")
    return shift, scale


def _layers(tensors: Dict[str, np.ndarray]) -> List[Tuple[np.ndarray, np.ndarray]]:
    """`policy.0..L-1` as (weight, bias), checked to chain; PolicyError otherwise."""
    found: Dict[int, Dict[str, np.ndarray]] = {}
    for name, a in tensors.items():
        if name in _OBS_MAP:
            continue
        m = _LAYER.match(name)
        if m is None:
            raise PolicyError(
                f"unknown tensor {name} (a policy has policy.<layer>.weight|bias and "
                "optionally policy.obs_shift|obs_scale)"
            )
        found.setdefault(int(m.group(1)), {})[m.group(2)] = a
    if not found or sorted(found) != list(range(len(found))):
        raise PolicyError(f"policy layers {sorted(found)}: expected 0..L-1")
    layers = []
    for l in range(len(found)):
        if set(found[l]) != {"weight", "bias"}:
            raise PolicyError(f"policy.{l} lacks its weight or bias")
        w, b = found[l]["weight"], found[l]["bias"]
        if w.ndim != 2 or b.shape != (w.shape[0],):
            raise PolicyError(f"policy.{l}: weight {list(w.shape)} and bias {list(b.shape)} do not fit")
        if layers and w.shape[1] != layers[-1][0].shape[0]:
            raise PolicyError(f"policy.{l} takes {w.shape[1]} inputs, policy.{l - 1} gives {layers[-1][0].shape[0]}")
        layers.append((w, b))
    return layers


class Policy:
    """The policy network and head of an initial-policy file, and its updates."""

    def __init__(self, tensors: Dict[str, np.ndarray], spec: dict, obs_dim: int, action_dim: int):
        self.layers = _layers(tensors)
        self.obs_map = _obs_map(tensors)
        act = spec.get("activation")
        head = spec.get("head")
        if act not in ACTIVATIONS:
            raise PolicyError(f"activation {act!r}: this policy knows {', '.join(ACTIVATIONS)}")
        if head not in HEADS:
            raise PolicyError(f"head {head!r}: this policy knows {', '.join(HEADS)}")
        self.activation, self.head = act, head
        try:
            if head == "tanh_gaussian":
                self.log_std_min = np.float32(float(spec["log_std_min"]))
                self.log_std_max = np.float32(float(spec["log_std_max"]))
            else:
                self.noise = np.float32(float(spec["exploration_noise"]))
        except (KeyError, TypeError, ValueError) as e:
            raise PolicyError(f"head {head} lacks {e}") from None
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.pool = None
        net_obs = obs_dim
        if spec.get("obs_pool") is not None:
            try:
                tail, width = int(spec["obs_pool"]["tail"]), int(spec["obs_pool"]["width"])
            except (KeyError, TypeError, ValueError) as e:
                raise PolicyError(f"obs_pool lacks or garbles {e}") from None
            if not (0 < tail <= obs_dim and width > 1):
                raise PolicyError(f"obs_pool tail {tail} width {width} does not fit an observation of {obs_dim}")
            self.pool = (obs_dim - tail, width)
            net_obs = obs_dim - tail + -(-tail // width)
        out = 2 * action_dim if head == "tanh_gaussian" else action_dim
        if self.layers[0][0].shape[1] != net_obs or self.layers[-1][0].shape[0] != out:
            raise PolicyError(
                f"the network maps {self.layers[0][0].shape[1]} -> {self.layers[-1][0].shape[0]}, "
                f"a {head} policy of obs {obs_dim} action {action_dim} maps {net_obs} -> {out}"
            )
        if self.obs_map is not None and self.obs_map[0].shape != (net_obs,):
            raise PolicyError(f"policy.obs_shift has {self.obs_map[0].shape[0]} values, the network's input {net_obs}")
        self.spec = dict(spec)
        #: Version of the weights in use: 0 = the initial ones, then the PolicyUpdate's.
        self.version = 0

    @classmethod
    def from_bytes(cls, data: bytes) -> "Policy":
        tensors, meta = read_safetensors(data)
        if meta.get("format") != FORMAT:
            raise PolicyError(
                f"not an hdsac initial policy (metadata format {meta.get('format')!r}, expected "
                f"{FORMAT!r}; write one with `hdsac policy init`)"
            )
        try:
            spec = json.loads(meta["policy"])
            obs_dim, action_dim = int(meta["obs_dim"]), int(meta["action_dim"])
        except (KeyError, ValueError) as e:
            raise PolicyError(f"the policy's metadata lacks or garbles {e}") from None
        if not isinstance(spec, dict):
            raise PolicyError("the policy's metadata 'policy' is not a JSON object")
        return cls(tensors, spec, obs_dim, action_dim)

    @classmethod
    def from_file(cls, path: str) -> "Policy":
        try:
            with open(path, "rb") as f:
                data = f.read()
        except OSError as e:
            raise PolicyError(f"cannot read the policy {path}: {e}") from e
        try:
            return cls.from_bytes(data)
        except PolicyError as e:
            raise PolicyError(f"{path}: {e}") from None

    def tensors(self) -> Dict[str, np.ndarray]:
        out = {}
        for l, (w, b) in enumerate(self.layers):
            out[f"policy.{l}.weight"], out[f"policy.{l}.bias"] = w, b
        if self.obs_map is not None:
            out[_OBS_MAP[0]], out[_OBS_MAP[1]] = self.obs_map
        return out

    def update(self, data: bytes, version: int) -> None:
        """Takes the tensors of a PolicyUpdate's `safetensors` as version `version`, all or
        nothing (`apply_update` of actor.rs): PolicyError for an old version, malformed bytes, an
        unknown tensor or another shape; the weights in use stay then."""
        if version <= self.version:
            raise PolicyError(f"version {version} is not newer than {self.version}")
        tensors, _ = read_safetensors(data)
        current = self.tensors()
        for name, a in tensors.items():
            if name not in current:
                raise PolicyError(f"unknown tensor {name}")
            if a.shape != current[name].shape:
                raise PolicyError(f"tensor {name} has shape {list(a.shape)}, the policy {list(current[name].shape)}")
        current.update(tensors)
        self.layers = _layers(current)
        self.obs_map = _obs_map(current)
        self.version = version

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """The network's output for one observation (float32)."""
        x = np.asarray(obs, dtype=np.float32)
        if self.pool is not None:
            head, width = self.pool
            tail = x[head:]
            x = np.concatenate([x[:head], [tail[i : i + width].min() for i in range(0, len(tail), width)]]).astype(np.float32)
        if self.obs_map is not None:
            x = (x - self.obs_map[0]) * self.obs_map[1]
        last = len(self.layers) - 1
        for l, (w, b) in enumerate(self.layers):
            x = w @ x + b
            if l < last:
                if self.activation == "gelu":
                    x = _HALF * x * (_ONE + np.tanh(_GELU_K * (x + _GELU_C * x * x * x)))
                else:
                    x = np.maximum(x, np.float32(0.0))
        return x

    def act_with_noise(self, obs: np.ndarray, eps: np.ndarray) -> np.ndarray:
        """The stochastic action for the standard-normal draw `eps` (`act_with_noise`)."""
        out = self.forward(obs)
        ad = self.action_dim
        eps = np.asarray(eps, dtype=np.float32)
        if self.head == "tanh_gaussian":
            ls = np.clip(out[ad:], self.log_std_min, self.log_std_max)
            return np.tanh(out[:ad] + np.exp(ls) * eps)
        return np.clip(np.tanh(out) + eps * self.noise, np.float32(-1.0), np.float32(1.0))

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action: tanh of the mean (`tanh_gaussian`) or of the output."""
        return np.tanh(self.forward(obs)[: self.action_dim])

    def act(self, obs: np.ndarray, deterministic: bool, rng: Optional[np.random.Generator] = None) -> np.ndarray:
        """The action for one observation: the mean, or a draw of eps from `rng`."""
        if deterministic:
            return self.mean_action(obs)
        if rng is None:
            raise ValueError("a stochastic action needs a random generator")
        return self.act_with_noise(obs, rng.standard_normal(self.action_dim, dtype=np.float32))
