"""ArmSim arm-steps per second on the `wall` map, both continuous-collision backends (eager
torch operations and the compiled kernel, arm_env.world.ccd) at 64, 4096 and 65536 arms in the
same process, against a per-arm Python/NumPy implementation of the same rules
(arm_env.world.reference.step); the compiled kernel's first-call compile and cache-load times.

python benchmarks/sim.py [--quick] [--device cpu|cuda]
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import os
import resource
import subprocess
import sys
import tempfile

import numpy as np
import torch

from arm_env import ArmSim
from arm_env.world import reference as ref
from arm_env.world.collision import obstacle_rectangles
from experiment_tools.benchmark import median_seconds, parse_args, report


def peak_memory_mb(device: str) -> float:
    if device.startswith("cuda"):
        return torch.cuda.max_memory_allocated() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def first_call_seconds() -> dict[str, float]:
    """Seconds to make a compiled simulator in a fresh process with an empty kernel cache
    (the compile) and again with the cache it left (the load), without the imports."""
    code = (
        "import time, torch, arm_env\n"
        "start = time.perf_counter()\n"
        "arm_env.ArmSim('wall', backend='compiled')\n"
        "print(time.perf_counter() - start)\n"
    )
    seconds = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for name in ("compile_seconds", "cached_load_seconds"):
            done = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            seconds[name] = float(done.stdout.split()[-1])
    return seconds


def main() -> None:
    args = parse_args(__doc__.splitlines()[0], steps=(int, 10, "steps per timed run"))
    sizes = (64, 512) if args.quick else (64, 4096, 65536)
    ratio_at = sizes[1]  # 4096 in the full run
    # the compiled kernel runs on CPU tensors; on CUDA the eager backend is what runs
    backends = ("eager", "compiled") if args.device == "cpu" else ("eager",)
    sims = {b: ArmSim("wall", device=args.device, backend=b) for b in backends}
    sim = sims["eager"]
    g = torch.Generator().manual_seed(0)

    # the per-arm baseline: its rate does not depend on the batch, so time it on 64 arms
    q0 = sim.sample_free(64, g).cpu().double().numpy()
    dq0 = ((torch.rand(64, 3, generator=g) * 2 - 1) * sim.max_step * 1.5).double().numpy()
    occupancy = sim.map.occupancy.numpy()
    lengths = np.array(sim.params.lengths)
    boxes = obstacle_rectangles(sim.map.occupancy).numpy()  # the boxes the simulator uses
    rule = (sim.max_step, sim.params.contact_tolerance, sim.margin, boxes)

    def baseline():
        for q, dq in zip(q0, dq0):
            ref.step(q, dq, lengths, occupancy, *rule)

    t_base = median_seconds(baseline, args.repeats) / 64
    rates = {b: {} for b in backends}
    memory = {}
    exact = {b: ArmSim("wall", device=args.device, dtype=torch.float64, backend=b) for b in sims}
    agree, agree32, motions = 0, 0, 0
    for size in sizes:
        q = sim.sample_free(size, g).to(args.device)
        dq = ((torch.rand(size, 3, generator=g) * 2 - 1) * sim.max_step * 1.5).to(args.device)
        steps = max(1, args.steps if size <= 4096 else args.steps // 5)
        for backend in backends:

            def run(q=q, dq=dq, steps=steps, sim=sims[backend]):
                state = q
                for _ in range(steps):
                    state = sim.step(state, dq).q

            seconds = median_seconds(run, args.repeats, args.device) / (steps * size)
            rates[backend][str(size)] = 1.0 / seconds
            if backend == "compiled" or len(backends) == 1:
                memory[str(size)] = peak_memory_mb(args.device)
                if size == ratio_at:
                    t_ours = seconds
        # the backends on the same motions: blocked flags in float64 (the agreement the
        # compiled backend promises) and in float32 (rounding may tip a graze)
        flags = [exact[b].step(q.double(), dq.double()).blocked for b in backends]
        flags32 = [sims[b].step(q, dq).blocked for b in backends]
        agree += int((flags[0] == flags[-1]).sum())
        agree32 += int((flags32[0] == flags32[-1]).sum())
        motions += size
    # the per-arm reference agrees with the simulator on the baseline's arms
    ours = sims[backends[-1]].step(
        torch.from_numpy(q0).float().to(args.device), torch.from_numpy(dq0).float().to(args.device)
    )
    blocked = np.array([ref.step(q, dq, lengths, occupancy, *rule)[1] for q, dq in zip(q0, dq0)])
    more = {}
    if "compiled" in backends:
        more["compiled_vs_eager"] = {
            s: rates["compiled"][s] / rates["eager"][s] for s in rates["compiled"]
        }
        if not args.quick:  # two fresh processes, one of them compiling: seconds
            more.update(first_call_seconds())
    report(
        "sim",
        t_base,
        t_ours,
        "per-arm Python/NumPy step with the same continuous-collision rule "
        f"(arm_env.world.reference.step); ratio at {ratio_at} arms, {backends[-1]} backend",
        args.device,
        arms_for_ratio=ratio_at,
        arm_steps_per_second=rates,
        baseline_arm_steps_per_second=1.0 / t_base,
        peak_memory_mb=memory,
        blocked_agreement=agree / motions,
        blocked_agreement_float32=agree32 / motions,
        reference_agreement=float((ours.blocked.cpu().numpy() == blocked).mean()),
        threads=torch.get_num_threads(),
        contact_tolerance=sim.params.contact_tolerance,
        collision=sim.obstacles.method,
        **more,
    )


if __name__ == "__main__":
    main()
