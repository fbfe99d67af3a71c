"""Reference forward pass of a tt4 MLP policy checkpoint, independent of the Rust code.

Usage: forward.py CHECKPOINT OBS_JSON
OBS_JSON holds a list of observations (lists of floats). Prints a JSON object with the mean
actions ("actions", one list per observation) and the checkpoint's "variance", "obs_space" and
"iteration", as read from the safetensors metadata.

The network: o' = float32((o - obs_mean) / obs_std) computed in float64, then for each layer l
h = h @ W_l.T + b_l in float32 (weights are [out, in] as in torch.nn.Linear), ReLU on all layers
but the last.
"""

import json
import sys

import numpy as np
from safetensors import safe_open


def load(path):
    with safe_open(path, framework="np") as f:
        meta = f.metadata()
        tensors = {name: f.get_tensor(name) for name in f.keys()}
    if meta.get("format") != "tt4-mlp-policy" or meta.get("activation") != "relu":
        raise SystemExit(f"{path}: not a tt4 ReLU MLP policy checkpoint: {meta}")
    hidden = json.loads(meta["hidden"])
    layers = []
    for l in range(len(hidden) + 1):
        w = tensors[f"layers.{l}.weight"]
        b = tensors[f"layers.{l}.bias"]
        assert w.dtype == np.float32 and b.dtype == np.float32
        assert w.shape[0] == b.shape[0]
        layers.append((w, b))
    assert layers[0][0].shape[1] == int(meta["obs_dim"])
    assert layers[-1][0].shape[0] == int(meta["action_dim"])
    for (w, _), h in zip(layers, hidden):
        assert w.shape[0] == h
    return meta, layers


def forward(meta, layers, obs):
    mean = np.array(json.loads(meta["obs_mean"]), dtype=np.float32).astype(np.float64)
    std = np.array(json.loads(meta["obs_std"]), dtype=np.float32).astype(np.float64)
    h = ((np.asarray(obs, dtype=np.float64) - mean) / std).astype(np.float32)
    for l, (w, b) in enumerate(layers):
        h = h @ w.T + b
        if l + 1 < len(layers):
            h = np.maximum(h, np.float32(0.0))
    return h.astype(np.float64)


def main():
    meta, layers = load(sys.argv[1])
    with open(sys.argv[2]) as f:
        obs = json.load(f)
    actions = forward(meta, layers, obs)
    variance = np.array(json.loads(meta["variance"]), dtype=np.float32).astype(np.float64)
    print(json.dumps({
        "actions": actions.tolist(),
        "variance": variance.tolist(),
        "obs_space": meta["obs_space"],
        "iteration": int(meta["iteration"]),
    }))


if __name__ == "__main__":
    main()
