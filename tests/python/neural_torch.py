"""PyTorch reference for shoal-neural (tests/it/neural_torch.rs).

ShoalNet is the module whose state_dict() layout shoal-neural reads and writes:
  nets.{k}.layers.{l}.weight [out, in], nets.{k}.layers.{l}.bias [out]   (k: 0..4 per-dof, 0 joint)
  input_mean, input_std [inputs], output_mean, output_std [4]           (buffers)
with safetensors metadata format=shoal-neural-v1, architecture, activation, input_kind, hidden.

  neural_torch.py train INIT.safetensors CASE.json   -> JSON {"losses": [...], "params": [...]}
      loads the initial weights, takes normalised inputs/targets, the row indices of each step,
      the optimiser and learning rate from CASE.json, runs len(rows) steps, prints the loss
      before each step (float64 throughout). With "rows_per_target": k, target i is the mean
      output over input rows i*k .. i*k+k-1 (window targets).
  neural_torch.py export OUT.safetensors CASE.json   -> JSON {"outputs": [[...], ...]}
      builds a model with torch's own initialisation (torch.manual_seed), non-trivial
      normalisation, trains it a few Adam steps, saves it with safetensors.torch.save_file and
      prints its outputs on CASE.json's raw inputs. With "members": n, an ensemble
      (ShoalEnsemble) of n such models, seeds seed..seed+n-1, and the mean of their outputs.
"""

import json
import sys

import torch
import torch.nn.functional as F
from safetensors import safe_open
from safetensors.torch import save_file

ACTIVATIONS = {
    "sigmoid": torch.sigmoid,
    "tanh": torch.tanh,
    "relu": F.relu,
    "leaky-relu": lambda x: F.leaky_relu(x, 0.01),
    "elu": F.elu,
    "selu": F.selu,
    "swish": F.silu,
}


class Mlp(torch.nn.Module):
    def __init__(self, sizes):
        super().__init__()
        self.layers = torch.nn.ModuleList(
            [torch.nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:])]
        )

    def forward(self, x, act):
        for layer in self.layers[:-1]:
            x = act(layer(x))
        return self.layers[-1](x)


class ShoalNet(torch.nn.Module):
    def __init__(self, architecture, activation, inputs, hidden, input_kind="thrust"):
        super().__init__()
        self.architecture = architecture
        self.activation = activation
        self.input_kind = input_kind
        self.hidden = hidden
        count, outs = (4, 1) if architecture == "per-dof" else (1, 4)
        sizes = [inputs, *hidden, outs]
        self.nets = torch.nn.ModuleList([Mlp(sizes) for _ in range(count)])
        self.register_buffer("input_mean", torch.zeros(inputs))
        self.register_buffer("input_std", torch.ones(inputs))
        self.register_buffer("output_mean", torch.zeros(4))
        self.register_buffer("output_std", torch.ones(4))

    def forward_normalised(self, x):
        act = ACTIVATIONS[self.activation]
        return torch.cat([net(x, act) for net in self.nets], dim=1)

    def forward(self, x):
        xn = (x - self.input_mean) / self.input_std
        return self.forward_normalised(xn) * self.output_std + self.output_mean

    def metadata(self):
        return {
            "format": "shoal-neural-v1",
            "architecture": self.architecture,
            "activation": self.activation,
            "input_kind": self.input_kind,
            "hidden": ",".join(str(h) for h in self.hidden),
        }


def load(path):
    with safe_open(path, framework="pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    hidden = [int(h) for h in meta["hidden"].split(",")]
    net = ShoalNet(
        meta["architecture"], meta["activation"], tensors["input_mean"].shape[0], hidden,
        meta["input_kind"],
    ).double()
    net.load_state_dict(tensors, strict=True)
    return net


def make_optimizer(name, params, lr):
    if name == "sgd":
        return torch.optim.SGD(params, lr=lr)
    if name == "adam":
        return torch.optim.Adam(params, lr=lr)
    if name == "rmsprop":
        return torch.optim.RMSprop(params, lr=lr)
    if name == "adagrad":
        return torch.optim.Adagrad(params, lr=lr)
    raise SystemExit(f"unknown optimizer {name}")


def train(init_path, case_path):
    torch.set_default_dtype(torch.float64)
    case = json.load(open(case_path))
    net = load(init_path)
    x = torch.tensor(case["x"], dtype=torch.float64)
    y = torch.tensor(case["y"], dtype=torch.float64)
    opt = make_optimizer(case["optimizer"], net.parameters(), case["lr"])
    # Window targets: target i belongs to input rows i*k .. i*k+k-1 and is compared with the
    # mean of the outputs on them.
    k = case.get("rows_per_target", 1)
    losses = []
    for rows in case["rows"]:
        idx = torch.tensor(rows, dtype=torch.long)
        opt.zero_grad()
        ridx = (idx[:, None] * k + torch.arange(k)[None, :]).flatten()
        pred = net.forward_normalised(x[ridx]).view(len(rows), k, -1).mean(dim=1)
        err2 = (pred - y[idx]) ** 2
        if net.architecture == "per-dof":
            # Each 1-output network minimises its own MSE: the sum of the four losses.
            objective = err2.mean(dim=0).sum()
        else:
            objective = err2.mean()
        objective.backward()
        opt.step()
        losses.append(err2.mean().item())
    params = [p.item() for p in torch.cat([p.detach().flatten() for p in net.parameters()])]
    print(json.dumps({"losses": losses, "params": params}))


class ShoalEnsemble(torch.nn.Module):
    """An ensemble file's layout: member m's ShoalNet state_dict under members.{m}., and the
    metadata of the (shared) member spec plus members=<count>. Output: the members' mean."""

    def __init__(self, members):
        super().__init__()
        self.members = torch.nn.ModuleList(members)

    def forward(self, x):
        return torch.stack([m(x) for m in self.members]).mean(dim=0)

    def metadata(self):
        return {**self.members[0].metadata(), "members": str(len(self.members))}


def torch_trained_net(case, dtype, seed):
    torch.manual_seed(seed)
    net = ShoalNet(case["architecture"], case["activation"], 8, case["hidden"]).to(dtype)
    net.input_mean.copy_(torch.tensor([0.5, 0.0, 0.1, 0.0, 200.0, -30.0, 10.0, 40.0]))
    net.input_std.copy_(torch.tensor([0.4, 0.2, 0.1, 0.1, 600.0, 400.0, 300.0, 150.0]))
    net.output_mean.copy_(torch.tensor([0.01, -0.02, 0.0, 0.003]))
    net.output_std.copy_(torch.tensor([0.2, 0.15, 0.1, 0.05]))
    # A few Adam steps on a made-up target, so the weights are torch-trained, not just init.
    g = torch.Generator().manual_seed(seed)
    xs = torch.randn(256, 8, generator=g, dtype=dtype)
    ys = torch.tanh(xs[:, :4] - 0.5 * xs[:, 4:])
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(20):
        opt.zero_grad()
        ((net.forward_normalised(xs) - ys) ** 2).mean().backward()
        opt.step()
    return net


def export(out_path, case_path):
    case = json.load(open(case_path))
    dtype = torch.float64 if case["dtype"] == "f64" else torch.float32
    members = case.get("members")
    if members is None:
        net = torch_trained_net(case, dtype, case["seed"])
    else:
        net = ShoalEnsemble([torch_trained_net(case, dtype, case["seed"] + m) for m in range(members)])
    state = {k: v.detach().contiguous() for k, v in net.state_dict().items()}
    save_file(state, out_path, metadata=net.metadata())
    with torch.no_grad():
        out = net(torch.tensor(case["inputs"], dtype=dtype))
    print(json.dumps({"outputs": out.double().tolist()}))


if __name__ == "__main__":
    mode, path, case = sys.argv[1:4]
    {"train": train, "export": export}[mode](path, case)
