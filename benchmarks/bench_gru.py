"""Where the per-human GRU's time goes, at the shapes of one DSAC update.

Usage::

    .venv/bin/python benchmarks/bench_gru.py [--threads 1] [--repeats 15] [--bf16-products]

The GRU is about half of an update (``bench_update.py --profile``). This splits it into the
forward pass with and without autograd and the hand-written backward pass, for E = 2 members
over N = 1,200 sequences (batch 200 x 6 humans) of 7 steps: the critics' shape. It also
times the pieces of one recurrence step. Times are the median of the thread's CPU time
(``time.thread_time``), which another process on the same core inflates much less than
wall time.

``--bf16-products`` also runs the forward recurrence products in bfloat16 (this CPU has
AMX-BF16 tiles; state, gates and backward stay float32) and prints the time against
float32 and the error it adds. The package does not do this (see README, Speed).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from collections.abc import Callable, Iterator

import torch

from drmpc.policy.networks import EnsembleGRU, _gru_plan

HIDDEN, INPUT, STEPS, SEQUENCES, MEMBERS = 64, 2, 7, 1200, 2


def cpu_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.thread_time()
        fn()
        out.append((time.thread_time() - t0) * 1e3)
    return statistics.median(out)


@contextlib.contextmanager
def bf16_products() -> Iterator[None]:
    """Swap ``torch.bmm`` for one with bfloat16 operands and a float32 result, then restore."""
    plain = torch.bmm

    def bmm(a: torch.Tensor, b: torch.Tensor, *, out: torch.Tensor | None = None) -> torch.Tensor:
        result = plain(a.bfloat16(), b.bfloat16()).float()
        return result if out is None else out.copy_(result)

    torch.bmm = bmm  # type: ignore[assignment]
    try:
        yield
    finally:
        torch.bmm = plain


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--bf16-products", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    gru = EnsembleGRU(MEMBERS, INPUT, HIDDEN)
    x = torch.randn(STEPS, INPUT, SEQUENCES)
    plan = _gru_plan(torch.full((SEQUENCES,), STEPS, dtype=torch.int64), STEPS)

    def forward() -> torch.Tensor:
        return gru(x, plan)

    def forward_backward() -> None:
        gru.zero_grad(set_to_none=True)
        forward().sum().backward()

    def no_grad() -> None:
        with torch.no_grad():
            forward()

    print(
        f"GRU, E={MEMBERS} members x N={SEQUENCES} sequences x {STEPS} steps, hidden {HIDDEN}, "
        f"{args.threads} thread(s), median CPU ms of {args.repeats}:"
    )
    fwd, both, nog = (cpu_ms(f, args.repeats) for f in (forward, forward_backward, no_grad))
    print(f"  forward with autograd {fwd:.2f}, backward {both - fwd:.2f}, no grad {nog:.2f}")

    w_fwd, _ = (w.detach() for w in gru._packed_weights())
    hx = torch.randn(MEMBERS, HIDDEN + 1 + INPUT, SEQUENCES)
    g = torch.randn(MEMBERS, 3 * HIDDEN, SEQUENCES)
    cand = torch.empty(MEMBERS, HIDDEN, SEQUENCES)
    many = args.repeats * 10
    scratch = torch.empty_like(g)
    product = cpu_ms(lambda: torch.bmm(w_fwd, hx, out=scratch), many)
    gflops = 2 * MEMBERS * 3 * HIDDEN * hx.shape[1] * SEQUENCES / product / 1e6
    print(f"  one step: recurrence product {product * 1e3:.0f} us ({gflops:.0f} GFLOP/s)")
    sig = cpu_ms(lambda: scratch[:, : 2 * HIDDEN].sigmoid_(), many)
    print(f"  one step: sigmoid of r, z {sig * 1e3:.0f} us")
    tanh = cpu_ms(
        lambda: torch.addcmul(g[:, :HIDDEN], g[:, :HIDDEN], g[:, 2 * HIDDEN :], out=cand).tanh_(),
        many,
    )
    print(f"  one step: candidate (addcmul + tanh) {tanh * 1e3:.0f} us")

    if args.bf16_products:
        reference = forward().detach()
        forward_backward()
        grad = gru.weight_hh.grad
        assert grad is not None
        grad_ref = grad.clone()
        with bf16_products():
            fwd16, both16 = (cpu_ms(f, args.repeats) for f in (forward, forward_backward))
            err = float((forward().detach() - reference).abs().max())
            forward_backward()
            grad = gru.weight_hh.grad
            assert grad is not None
            grad_err = float((grad - grad_ref).norm() / grad_ref.norm())
        print(
            f"  bf16 forward products: forward {fwd16:.2f} (float32 {fwd:.2f}), forward + "
            f"backward {both16:.2f} (float32 {both:.2f}), ratio {both16 / both:.2f}; "
            f"max output error {err:.1e}, relative W_hh gradient error {grad_err:.1e}"
        )


if __name__ == "__main__":
    main()
