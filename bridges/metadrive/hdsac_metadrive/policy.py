"""The onboard actor's policy: hdsac's own, from the extension module (`hdsac_native.Policy`,
built from the workspace by `scripts/setup-metadrive.sh`), so the bridge acts and takes updates
exactly as the Rust actor does; nothing of the network, its head or the update rules is copied
into Python.

- `hdsac_native.Policy(policy_bytes, seed)`: the algorithm of an initial-policy file (`hdsac
  policy init`, or `<out>/workers/initial-policy.safetensors` of a session with `--actor
  onboard`; format `hdsac-policy/1`, train/src/policy_file.rs) with `obs_dim`, `action_dim`,
  `version` (0, then the last update taken), `algorithm` and `spec`.
- `act(obs, deterministic)`: the action (a list of floats) for a list or numpy array of
  `obs_dim` finite values; the head's mean, or a sample whose standard-normal draw comes from
  the policy's own Rust stream (seeded at construction, `reseed(seed)`). `act_with_noise(obs,
  eps)`: the sample for a given draw (what `hdsac policy act --eps` prints).
- `update(safetensors, version)`: a PolicyUpdate as the Rust actor takes it (`take_update` of
  train/src/policy_file.rs): the version above the one in use by 1..=`VERSION_WINDOW`, every
  tensor one of the policy's, of its shape and finite, all or nothing; a refused one raises
  ValueError naming why and the weights in use stay.
"""

from __future__ import annotations

from typing import Optional


class PolicyError(ValueError):
    """A policy file (or a PolicyUpdate) the bridge cannot use."""


def load(path: str, seed: int = 0, hdsac_bin: Optional[str] = None, module=None):
    """The `hdsac_native.Policy` of the initial-policy file `path`, its stochastic draws seeded
    by `seed`. PolicyError when the file cannot be read or is not a policy;
    `native.NativeModuleError` when the module is missing or from another hdsac (checked
    against `hdsac_bin` when given)."""
    from .native import NativeModuleError, load_module

    if module is None:
        module = load_module(hdsac_bin)
    if not hasattr(module, "Policy"):
        # A module built before the policy moved into it (its version says the same hdsac).
        raise NativeModuleError(
            "the installed hdsac_native has no Policy (built from older sources): rebuild it "
            "(scripts/setup-metadrive.sh)"
        )
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise PolicyError(f"cannot read the policy {path}: {e}") from e
    try:
        return module.Policy(data, seed)
    except ValueError as e:
        raise PolicyError(
            f"{path}: {e} (write an initial policy with `hdsac policy init`)"
        ) from None
