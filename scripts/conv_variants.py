"""How fast the default model's convolutions run forward and backward, computed four ways.

The update spends most of its time in the convolutions' backward pass
(docs/explanation/performance.md). This script takes the four view
encoders of the default model (actor and critic, local and coarse view)
as the trainer builds them, feeds each a minibatch of the update's size
and times forward plus backward of its convolution stack, median of
``--repeats``, with the same weights computed as:

* ``channels-last``: ``nn.Conv2d`` on channels-last tensors, what the model runs;
* ``NCHW``: the same on contiguous NCHW tensors;
* ``no oneDNN``: channels-last with ``torch.backends.mkldnn`` off (PyTorch's own kernels);
* ``im2col``: padding, nine strided slices concatenated, one matmul per layer;
* ``grouped``: the actor's and the critic's encoder of one view as one
  convolution with ``groups=2`` (only where their input channels agree).

    python scripts/conv_variants.py             # 256 agent-samples, 2 threads
    python scripts/conv_variants.py --batch 512 --threads 1
"""

import argparse
import os
import statistics
import time

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from piloc.config import load_config, train_config, world_config  # noqa: E402
from piloc.env.build import make_env  # noqa: E402
from piloc.train.egocentric import critic_scalars  # noqa: E402
from piloc.train.models import build_model  # noqa: E402


def conv_stack(convs, x: torch.Tensor) -> torch.Tensor:
    """The encoder's convolutions (ReLU after each) on NCHW-shaped ``x``, as ViewEncoder runs them."""
    for conv in convs:
        x = conv(x).relu()
    return x


def im2col_stack(convs, view: torch.Tensor) -> torch.Tensor:
    """The same function on channels-last ``view`` [K, S, S, C]: nine strided slices and one matmul per layer."""
    x = view
    for conv in convs:
        stride = conv.stride[0]
        k, height, width, _ = x.shape
        padded = F.pad(x, (0, 0, 1, 1, 1, 1))
        out_h, out_w = (height - 1) // stride + 1, (width - 1) // stride + 1
        columns = torch.cat([padded[:, i:i + stride * (out_h - 1) + 1:stride, j:j + stride * (out_w - 1) + 1:stride]
                             for i in range(3) for j in range(3)], dim=3)       # [K, H', W', 9 C], (i, j, c) order
        weight = conv.weight.permute(0, 2, 3, 1).reshape(conv.out_channels, -1)  # [C', (i, j, c)]
        x = torch.addmm(conv.bias, columns.reshape(-1, columns.shape[-1]), weight.t()).reshape(k, out_h, out_w, -1)
        x = x.relu()
    return x


def grouped_stack(first, second, x: torch.Tensor) -> torch.Tensor:
    """Two encoders' convolutions as one with groups=2; ``x`` holds both inputs along channels."""
    for a, b in zip(first, second):
        x = F.conv2d(x, torch.cat([a.weight, b.weight]), torch.cat([a.bias, b.bias]), stride=a.stride,
                     padding=1, groups=2).relu()
    return x


def median_ms(step, repeats: int) -> float:
    for _ in range(3):
        step()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def backward_of(make_output, params):
    def step():
        for p in params:
            p.grad = None
        make_output().sum().backward()
    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=256, help="agent-samples per minibatch (the update's: 256)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=21)
    args = parser.parse_args()
    if min(args.batch, args.threads, args.repeats) < 1:
        parser.error("--batch, --threads and --repeats must be at least 1")
    torch.set_num_threads(args.threads)
    config = load_config("piloc", [])
    train, world = train_config(config), world_config(config)
    env = make_env(config, 4, split="train")
    observation = env.reset(seed=0)
    for _ in range(40):  # a lived-in observation
        observation, *_ = env.step(torch.randint(0, 4, (env.batch_size, env.n_agents)))
    scalars = critic_scalars(env.sim.targets_found, env.sim.step_count, world.n_targets, world.max_steps)
    model = build_model(train.network, observation, world.pheromone_max)
    inputs = model.prepare(observation["grid"], observation.get("pheromone"), observation.get("state"), scalars)
    repeat = -(-args.batch // (inputs["local"].shape[0] * inputs["local"].shape[1]))
    views = {name: inputs[key].flatten(0, 1).repeat(repeat, 1, 1, 1)[:args.batch].contiguous()
             for name, key in (("actor local", "local"), ("actor coarse", "coarse"),
                               ("critic local", "state_local"), ("critic coarse", "state_coarse"))}
    encoders = {"actor local": model.actor.local, "actor coarse": model.actor.coarse,
                "critic local": model.critic.local, "critic coarse": model.critic.coarse}
    print(f"forward + backward of each encoder's convolutions, {args.batch} agent-samples, {args.threads} threads, "
          f"median of {args.repeats} (ms)\n")
    print("| encoder | input | channels-last (the model) | NCHW | no oneDNN | im2col | grouped with its pair |")
    print("|---|---|---|---|---|---|---|")
    for name, view in views.items():
        convs = encoders[name].convs
        params = list(convs.parameters())
        nchw = view.permute(0, 3, 1, 2)  # channels-last memory, NCHW shape
        contiguous = nchw.contiguous()
        with torch.no_grad():  # every variant computes the model's function
            reference = conv_stack(convs, nchw).permute(0, 2, 3, 1)
            torch.testing.assert_close(im2col_stack(convs, view), reference, atol=1e-4, rtol=1e-4)
        row = [median_ms(backward_of(lambda: conv_stack(convs, nchw), params), args.repeats),
               median_ms(backward_of(lambda: conv_stack(convs, contiguous), params), args.repeats)]
        torch.backends.mkldnn.enabled = False
        try:
            row.append(median_ms(backward_of(lambda: conv_stack(convs, nchw), params), args.repeats))
        finally:
            torch.backends.mkldnn.enabled = True
        row.append(median_ms(backward_of(lambda: im2col_stack(convs, view), params), args.repeats))
        pair = name.replace("actor", "critic") if name.startswith("actor") else name.replace("critic", "actor")
        other = views[pair]
        if other.shape == view.shape and name.startswith("actor"):
            both = torch.cat([view, other], dim=3).permute(0, 3, 1, 2)
            pair_params = params + list(encoders[pair].convs.parameters())
            with torch.no_grad():
                torch.testing.assert_close(grouped_stack(convs, encoders[pair].convs, both)[:, :reference.shape[3]],
                                           reference.permute(0, 3, 1, 2), atol=1e-4, rtol=1e-4)
            grouped = median_ms(backward_of(lambda: grouped_stack(convs, encoders[pair].convs, both), pair_params),
                                args.repeats)
            separate = row[0] + median_ms(backward_of(lambda: conv_stack(encoders[pair].convs,
                                                                         other.permute(0, 3, 1, 2)),
                                                      list(encoders[pair].convs.parameters())), args.repeats)
            grouped_cell = f"{grouped:.1f} (separately {separate:.1f})"
        else:
            grouped_cell = "—"
        shape = "x".join(str(d) for d in view.shape[1:])
        print(f"| {name} | {shape} | " + " | ".join(f"{t:.1f}" for t in row) + f" | {grouped_cell} |")


if __name__ == "__main__":
    main()
