"""Time one full DSAC update (batch 200) and the actor's batch-1 forward.

Usage::

    .venv/bin/python benchmarks/bench_update.py [--threads 1 2] [--repeats 30] [--profile]
        [--humans full|random] [--batch 200] [--dtype float32|bfloat16] [--overlap]

One update = target (actor at s', both target critics at s and s'), critic loss and step,
actor loss and step, temperature step, Polyak update.  ``--humans full`` is the paper's
simulator (6 humans, all observed with full histories); ``random`` draws each slot's valid
length uniformly in 0..H.  Budget: 37,500 data steps x 2 updates in <= 60 min on this 2-core
machine means an update must take under 48 ms less the data step's share (about 3 ms), and
under 24 ms for the 30-minute aim.

Two ideas this benchmark measures and the package does not use: ``--dtype bfloat16`` runs
networks, optimisers and batches in bfloat16 (this CPU has AMX-BF16 tiles), and
``--overlap`` times the target pass (no gradient) and the critic and actor forward and
backward passes one after the other on all threads, against the two run at once in two
Python threads of one torch thread each.
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time
from collections import defaultdict
from typing import Any

import numpy as np
import torch

from drmpc.core.config import ObservationConfig
from drmpc.policy.networks import (
    DRMPCActor,
    DRMPCCritic,
    cat_inputs,
    obs_to_tensors,
    prepare_inputs,
)
from drmpc.rl.buffer import ReplayBuffer, TorchBatch, batch_to_torch, synthetic_observations
from drmpc.rl.dsac import DSACConfig, DSACLearner


def make_buffer(obs: ObservationConfig, n: int, humans: str, seed: int) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(obs, capacity=n)
    s = synthetic_observations(obs, n, rng)
    s2 = synthetic_observations(obs, n, rng)
    if humans == "full":
        for o in (s, s2):
            o["human_lengths"][:] = obs.history
            o["humans"] = rng.normal(0.0, 2.0, o["humans"].shape).astype(np.float32)
    for i in range(n):
        buf.add(
            {k: v[i] for k, v in s.items()},
            rng.uniform(-1, 1, 2).astype(np.float32),
            float(rng.normal()),
            {k: v[i] for k, v in s2.items()},
            bool(rng.random() < 0.02),
        )
    return buf


def timed(fn, repeats: int, warmup: int = 3) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


PHASES = (
    "dsac/target",
    "dsac/critic_forward",
    "dsac/actor_forward",
    "dsac/backward",
    "dsac/optimizers_temperatures_polyak",
)


def time_updates(learner: DSACLearner, batches: list, repeats: int) -> list[float]:
    counter = iter(range(10**9))
    return timed(lambda: learner.update(batches[next(counter) % len(batches)]), repeats)


def time_act(actor: DRMPCActor, single: dict) -> list[float]:
    g = torch.Generator().manual_seed(0)
    return timed(lambda: actor.act(single, exploration_std=0.15, generator=g), 200)


def _cast_batch(batch: TorchBatch, dtype: torch.dtype) -> TorchBatch:
    def cast(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: cast(v) for k, v in x.items()}
        return x.to(dtype) if torch.is_floating_point(x) else x

    return type(batch)(*(cast(getattr(batch, f)) for f in batch._fields))


def time_overlap(learner: DSACLearner, batch: TorchBatch, threads: int, repeats: int) -> None:
    """Target pass and critic + actor passes: in sequence on ``threads``, then concurrently."""
    s, s_next = prepare_inputs(batch.obs), prepare_inputs(batch.next_obs)
    gen_a, gen_b = torch.Generator().manual_seed(1), torch.Generator().manual_seed(2)
    b = s.batch_size

    def target() -> None:
        with torch.no_grad():
            nxt = learner.actor(s_next, exploration_std=0.1, generator=gen_a)
            enc = learner.target_critics.encode(cat_inputs(s, s_next))
            learner.target_critics.q_values(enc[:, b:], nxt.actions)

    def losses() -> None:
        enc = learner.critics.encode(s)
        q = learner.critics.q_values(enc, batch.executed_action[:, None])
        out = learner.actor(s, exploration_std=0.1, generator=gen_b)
        q_cells = learner.critics.q_values(enc.detach(), out.actions)
        (q.sum() + q_cells.sum()).backward()

    def both() -> None:
        worker = threading.Thread(target=target)
        worker.start()
        losses()
        worker.join()

    torch.set_num_threads(threads)
    t_target = statistics.median(timed(target, repeats))
    t_losses = statistics.median(timed(losses, repeats))
    torch.set_num_threads(1)
    t_both = statistics.median(timed(both, repeats))
    torch.set_num_threads(threads)
    print(
        f"overlap: target {t_target:.1f} + critic/actor passes {t_losses:.1f} = "
        f"{t_target + t_losses:.1f} ms in sequence on {threads} threads; "
        f"{t_both:.1f} ms at once (two Python threads, one torch thread each)"
    )


def profile(learner: DSACLearner, batches: list, rows: int = 25) -> None:
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    for b in batches[:3]:
        learner.update(b)
    n = 10
    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(n):
            learner.update(batches[i % len(batches)])
    events = prof.key_averages()
    by_name = {e.key: e for e in events}
    phase_total = sum(by_name[k].cpu_time_total for k in PHASES if k in by_name)
    print(f"\nprofile of {n} updates (torch.profiler; its overhead inflates the times)")
    for k in PHASES:
        if k in by_name:
            t = by_name[k].cpu_time_total
            print(f"  {k:42s} {t / n / 1e3:7.2f} ms/update  {100 * t / phase_total:5.1f}%")
    gru = sum(
        e.cpu_time_total for e in events if e.key in ("han/gru", "_EnsembleGRUFunctionBackward")
    )
    attn = sum(
        e.cpu_time_total for e in events if e.key in ("_SlotAttention", "_SlotAttentionBackward")
    )
    print(
        f"  human GRU, forward + backward, all passes {gru / n / 1e3:7.2f} ms/update  "
        f"{100 * gru / phase_total:5.1f}%"
    )
    print(
        f"  human-human attention core, fwd + bwd     {attn / n / 1e3:7.2f} ms/update  "
        f"{100 * attn / phase_total:5.1f}%"
    )
    total = sum(e.self_cpu_time_total for e in events)
    groups: dict[str, float] = defaultdict(float)
    for e in events:
        name = e.key
        if name.startswith(("dsac/", "han/")):
            continue  # range markers: their children hold the time
        if any(k in name for k in ("bmm", "baddbmm", "::mm", "addmm", "matmul")):
            groups["matrix products"] += e.self_cpu_time_total
        elif "GRU" in name:
            groups["GRU recurrence (Python glue)"] += e.self_cpu_time_total
        elif "SlotAttention" in name:
            groups["slot attention (Python glue)"] += e.self_cpu_time_total
        elif "adamw" in name.lower() or "foreach" in name or "Optimizer" in name:
            groups["optimisers + Polyak"] += e.self_cpu_time_total
        elif any(k in name for k in ("copy_", "cat", "stack", "index", "clone", "fill_", "zero")):
            groups["copies / fills / gathers"] += e.self_cpu_time_total
        elif name.startswith("aten::"):
            groups["elementwise + reductions"] += e.self_cpu_time_total
        else:
            groups["autograd engine + other"] += e.self_cpu_time_total
    print("  self time by kind of operation:")
    for k, v in sorted(groups.items(), key=lambda kv: -kv[1]):
        print(f"    {k:40s} {v / n / 1e3:7.2f} ms/update  {100 * v / total:5.1f}%")
    print(events.table(sort_by="self_cpu_time_total", row_limit=rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--batch", type=int, default=200)
    parser.add_argument("--humans", choices=("full", "random"), default="full")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--dtype", choices=("float32", "bfloat16"), default="float32")
    parser.add_argument("--overlap", action="store_true")
    args = parser.parse_args()
    dtype = getattr(torch, args.dtype)

    torch.manual_seed(0)
    obs = ObservationConfig()
    buf = make_buffer(obs, 2000, args.humans, seed=0)
    rng = np.random.default_rng(1)
    batches = [_cast_batch(batch_to_torch(buf.sample(args.batch, rng)), dtype) for _ in range(8)]
    single = obs_to_tensors({k: v[:1] for k, v in buf.obs.items()}, "cpu")
    single = {k: v.to(dtype) if torch.is_floating_point(v) else v for k, v in single.items()}

    print(f"torch {torch.__version__}, batch {args.batch}, humans {args.humans}, {args.dtype}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        actor, critic = DRMPCActor(obs).to(dtype), DRMPCCritic(obs).to(dtype)
        learner = DSACLearner(actor, critic, DSACConfig())
        if args.overlap:
            time_overlap(learner, batches[0], threads, args.repeats)
            continue
        upd = time_updates(learner, batches, args.repeats)
        act = time_act(learner.actor, single)
        med = statistics.median(upd)
        run_min = med * 2 * 37_500 / 60e3
        print(
            f"threads {threads}: update median {med:6.2f} ms (p10 {np.percentile(upd, 10):6.2f},"
            f" p90 {np.percentile(upd, 90):6.2f}); 75,000 updates = {run_min:5.1f} min; "
            f"actor act() at batch 1 median {statistics.median(act):5.2f} ms"
        )
        if args.profile:
            profile(learner, batches)


if __name__ == "__main__":
    main()
