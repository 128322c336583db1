"""Why a bf16 learner round is not much faster than fp32 on a CPU (issue #17): the round's op kinds at its own
shapes, each timed in bf16 and in fp32 in the same process, as bf16 / fp32 ratios (thread CPU time, one thread,
best of 3 blocks; shared machines). The matmuls gain from bf16 units (AMX, AVX-512 BF16); the elementwise ops
the round also runs (bias add, ReLU and its backward, casts) are slower per element in bf16 than in fp32 in
eager PyTorch, and at 2x64 hidden units they are as much of the round as the matmuls are.

    python benchmarks/bench_bf16_ops.py [--batch 1024] [--agents 3] [--hidden 64] [--compile]

--compile also times a 2x64 MLP forward + backward (the actor's shape) eager and under torch.compile, to see
whether fusing the elementwise work closes the gap (it needs a C++ compiler and takes a minute).
"""

from __future__ import annotations

import argparse
import time

import torch

from rma3c_ray.algorithms.core.runtime import bf16_unsupported, tune_malloc


def best_us(fn, reps: int = 200) -> float:
    for _ in range(10):
        fn()
    best = float("inf")
    for _ in range(3):
        t = time.thread_time()
        for _ in range(reps):
            fn()
        best = min(best, (time.thread_time() - t) / reps)
    return 1e6 * best


def op_table(n: int, B: int, h: int, obs: int) -> list[tuple[str, float, float]]:
    g = torch.Generator().manual_seed(0)
    rows = []
    base = {"x": torch.randn(n, B, h, generator=g), "o": torch.randn(n, B, obs, generator=g),
            "W": torch.randn(n, h, h, generator=g), "Wo": torch.randn(n, obs, h, generator=g),
            "b": torch.randn(n, 1, h, generator=g), "gr": torch.randn(n, B, h, generator=g)}
    times = {}
    for dt in (torch.float32, torch.bfloat16):
        t = {k: v.to(dt) for k, v in base.items()}
        x, o, W, Wo, b, gr = (t[k] for k in ("x", "o", "W", "Wo", "b", "gr"))
        scratch = x.clone()
        ops = {
            f"bmm ({n},{B},{h}) x ({n},{h},{h})": lambda: torch.bmm(x, W),
            "bmm, weight transposed (backward's layout)": lambda: torch.bmm(x, W.transpose(1, 2)),
            f"bmm ({n},{h},{B}) x ({n},{B},{h}) (weight gradient)": lambda: torch.bmm(x.transpose(1, 2), gr),
            f"baddbmm, bias ({n},1,{h})": lambda: torch.baddbmm(b, x, W),
            f"baddbmm, input ({n},{B},{obs})": lambda: torch.baddbmm(b, o, Wo),
            "ReLU in place": lambda: torch.relu_(scratch.copy_(x)),  # minus the copy, below
            "copy": lambda: scratch.copy_(x),
            "ReLU backward (threshold_backward)": lambda: torch.ops.aten.threshold_backward(gr, x, 0),
            "bias add (broadcast)": lambda: x + b,
            "sum over the batch (bias gradient)": lambda: gr.sum(1, keepdim=True),
            "cast to the other precision": lambda: x.to(torch.bfloat16 if dt == torch.float32 else torch.float32),
        }
        times[dt] = {name: best_us(fn) for name, fn in ops.items()}
        times[dt]["ReLU in place"] -= times[dt].pop("copy")  # relu_ needs fresh input each time: a copy first
    for name in times[torch.float32]:
        rows.append((name, times[torch.float32][name], times[torch.bfloat16][name]))
    return rows


def mlp_fwd_bwd(n: int, B: int, h: int, obs: int, act: int, compile_: bool) -> list[tuple[str, float, float]]:
    g = torch.Generator().manual_seed(0)

    def mlp(x, W1, b1, W2, b2, W3, b3, dt):  # the family's batched actor: casts as JointNets.set_precision does
        y = torch.relu(torch.baddbmm(b1.to(dt), x.to(dt), W1.to(dt)))
        y = torch.relu(torch.baddbmm(b2.to(dt), y, W2.to(dt)))
        return torch.baddbmm(b3.to(dt), y, W3.to(dt)).float()

    shapes = [(n, obs, h), (n, 1, h), (n, h, h), (n, 1, h), (n, h, act), (n, 1, act)]
    ps = [(0.1 * torch.randn(*s, generator=g)).requires_grad_(True) for s in shapes]
    x = torch.randn(n, B, obs, generator=g)
    rows = []
    for label, f in [("2x64 MLP forward + backward, eager", mlp)] + (
            [("the same under torch.compile", torch.compile(mlp))] if compile_ else []):
        us = []
        for dt in (torch.float32, torch.bfloat16):
            def step(f=f, dt=dt):
                f(x, *ps, dt).square().mean().backward()
            us.append(best_us(step, reps=50))
        rows.append((label, *us))
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=3)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--obs", type=int, default=18)
    ap.add_argument("--act", type=int, default=5)
    ap.add_argument("--compile", action="store_true", help="also time the MLP under torch.compile")
    args = ap.parse_args(argv)
    why = bf16_unsupported("cpu")
    if why:
        ap.exit(2, f"bench_bf16_ops: {why}\n")
    torch.set_num_threads(1)
    tune_malloc()
    n, B, h = args.agents, args.batch, args.hidden
    rows = op_table(n, B, h, args.obs) + mlp_fwd_bwd(n, B, h, args.obs, args.act, args.compile)
    print(f"one thread, thread CPU time, best of 3 blocks; torch {torch.__version__}")
    print("| op | fp32 (us) | bf16 (us) | bf16 / fp32 |\n|---|---|---|---|")
    for name, a, b in rows:
        print(f"| {name} | {a:.1f} | {b:.1f} | {b / a:.2f} |")


if __name__ == "__main__":
    main()
