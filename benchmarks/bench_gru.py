"""Where the per-human GRU's time goes, at the shapes of one DSAC update.

Usage::

    .venv/bin/python benchmarks/bench_gru.py [--threads 1] [--repeats 15] [--bf16-products]
        [--fused-gates]

The GRU is about half of an update (``bench_update.py --profile``). This splits it into the
forward pass with and without autograd and the hand-written backward pass, for E = 2 members
over N = 1,200 sequences (batch 200 x 6 humans) of 7 steps: the critics' shape. It also
times the pieces of one recurrence step. Times are the median of the thread's CPU time
(``time.thread_time``), which another process on the same core inflates much less than
wall time.

``--bf16-products`` also runs the forward recurrence products in bfloat16 (this CPU has
AMX-BF16 tiles; state, gates and backward stay float32) and prints the time against
float32 and the error it adds. The package does not do this (see README, Speed).

``--fused-gates`` compiles (``torch.utils.cpp_extension.load_inline``, g++ and ninja, about
45 s the first time) one C++ loop that does a forward step's gate work in a single pass
(sigmoid of r and z, the candidate's tanh, the state update), vectorised by GCC through
glibc's libmvec, and times it against PyTorch's four operations, a plain copy of the gate
buffer (one memory pass) and ``torch.exp`` over as many values as the step has
transcendentals. It shows whether fusing the gates would pay. The package does not do this
either (see README, Speed).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from collections.abc import Callable, Iterator

import torch

from drmpc.policy.networks import EnsembleGRU
from drmpc.policy.networks.inputs import _gru_plan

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


FUSED_GATES_SOURCE = r"""
#include <torch/extension.h>
#include <cmath>

// g = [r; z; W_hn h + b_hn] pre-activation (E, 3H, N), gin = W_in x + b_in (E, H, N), h (E, H, N).
// r and z are overwritten by their sigmoid; n = tanh(gin + r * ghn); h' = n + z * (h - n).
// tanh(x) = 2 / (1 + exp(-2x)) - 1 so that the loop needs only expf, which libmvec vectorises.
void gates(torch::Tensor g, torch::Tensor gin, torch::Tensor h, torch::Tensor n_out,
           torch::Tensor h_out) {
  const int64_t E = g.size(0), H = gin.size(1), N = g.size(2);
  float* G = g.data_ptr<float>();
  const float* GI = gin.data_ptr<float>();
  const float* HX = h.data_ptr<float>();
  float* NO = n_out.data_ptr<float>();
  float* HO = h_out.data_ptr<float>();
  for (int64_t e = 0; e < E; ++e) {
    for (int64_t j = 0; j < H; ++j) {
      float* __restrict r = G + e * g.stride(0) + j * N;
      float* __restrict z = G + e * g.stride(0) + (H + j) * N;
      const float* __restrict hn = G + e * g.stride(0) + (2 * H + j) * N;
      const float* __restrict gi = GI + e * gin.stride(0) + j * N;
      const float* __restrict hp = HX + e * h.stride(0) + j * N;
      float* __restrict no = NO + e * n_out.stride(0) + j * N;
      float* __restrict ho = HO + e * h_out.stride(0) + j * N;
#pragma omp simd
      for (int64_t i = 0; i < N; ++i) {
        const float rr = 1.0f / (1.0f + expf(-r[i]));
        const float zz = 1.0f / (1.0f + expf(-z[i]));
        r[i] = rr;
        z[i] = zz;
        const float c = 2.0f / (1.0f + expf(-2.0f * (gi[i] + rr * hn[i]))) - 1.0f;
        no[i] = c;
        ho[i] = c + zz * (hp[i] - c);
      }
    }
  }
}
"""


def fused_gates(repeats: int) -> None:
    """Time one forward step's gate work: PyTorch's operations against one fused C++ loop."""
    from torch.utils.cpp_extension import load_inline

    t0 = time.perf_counter()
    ext = load_inline(
        "drmpc_bench_fused_gates",
        cpp_sources=FUSED_GATES_SOURCE,
        functions=["gates"],
        extra_cflags=["-O3", "-march=native", "-ffast-math", "-fopenmp-simd"],
    )
    compile_s = time.perf_counter() - t0
    shape = (MEMBERS, HIDDEN, SEQUENCES)
    g0 = torch.randn(MEMBERS, 3 * HIDDEN, SEQUENCES)
    gin, h = torch.randn(shape), torch.randn(shape)
    g, n_out, h_out = torch.empty_like(g0), torch.empty(shape), torch.empty(shape)

    def eager() -> None:
        g.copy_(g0)
        g[:, : 2 * HIDDEN].sigmoid_()
        torch.addcmul(gin, g[:, :HIDDEN], g[:, 2 * HIDDEN :], out=n_out).tanh_()
        torch.lerp(n_out, h, g[:, HIDDEN : 2 * HIDDEN], out=h_out)

    def fused() -> None:
        g.copy_(g0)
        ext.gates(g, gin, h, n_out, h_out)

    eager()
    reference = h_out.clone()
    fused()
    err = float((h_out - reference).abs().max())
    copy = cpu_ms(lambda: g.copy_(g0), repeats)
    t_eager, t_fused = cpu_ms(eager, repeats) - copy, cpu_ms(fused, repeats) - copy
    values = torch.randn(3 * MEMBERS * HIDDEN * SEQUENCES)
    t_exp = cpu_ms(lambda: values.exp_().neg_(), repeats)
    print(
        f"  fused gates (compiled in {compile_s:.0f} s): one step's gate work {t_eager * 1e3:.0f} "
        f"us in PyTorch, {t_fused * 1e3:.0f} us fused ({t_eager / t_fused:.2f}x), max error "
        f"{err:.1e}; one memory pass (copy of the gate buffer) {copy * 1e3:.0f} us; torch.exp "
        f"over the step's {values.numel():,} transcendentals {t_exp * 1e3:.0f} us"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--bf16-products", action="store_true")
    parser.add_argument("--fused-gates", action="store_true")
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

    if args.fused_gates:
        fused_gates(args.repeats * 10)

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
