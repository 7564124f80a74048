"""ArmSim arm-steps per second on the `wall` map for batches of 1, 64, 4096 and 65536 arms,
against a per-arm Python/NumPy implementation of the same rules (arm_env.reference.step).

python benchmarks/sim.py [--quick] [--device cpu|cuda]
"""

from __future__ import annotations

import resource

import numpy as np
import torch

from arm_env import ArmSim
from arm_env import reference as ref
from arm_env.collision import obstacle_rectangles
from torchfuzzy.benchmark import median_seconds, parse_args, report


def peak_memory_mb(device: str) -> float:
    if device.startswith("cuda"):
        return torch.cuda.max_memory_allocated() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def main() -> None:
    args = parse_args(__doc__.splitlines()[0], steps=(int, 10, "steps per timed run"))
    sizes = (1, 64, 512) if args.quick else (1, 64, 4096, 65536)
    ratio_at = sizes[-2]  # 4096 in the full run
    sim = ArmSim("wall", device=args.device)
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

    # the same rules: the batched step agrees with the per-arm loop on these arms
    ours = sim.step(
        torch.from_numpy(q0).float().to(args.device), torch.from_numpy(dq0).float().to(args.device)
    )
    blocked = np.array([ref.step(q, dq, lengths, occupancy, *rule)[1] for q, dq in zip(q0, dq0)])
    agreement = float((ours.blocked.cpu().numpy() == blocked).mean())

    t_base = median_seconds(baseline, args.repeats) / 64
    rates, memory = {}, {}
    for size in sizes:
        q = sim.sample_free(size, g).to(args.device)
        dq = ((torch.rand(size, 3, generator=g) * 2 - 1) * sim.max_step * 1.5).to(args.device)
        steps = max(1, args.steps if size <= 4096 else args.steps // 5)

        def run(q=q, dq=dq, steps=steps):
            state = q
            for _ in range(steps):
                state = sim.step(state, dq).q

        seconds = median_seconds(run, args.repeats, args.device) / (steps * size)
        rates[str(size)] = 1.0 / seconds
        memory[str(size)] = peak_memory_mb(args.device)
        if size == ratio_at:
            t_ours = seconds
    report(
        "sim",
        t_base,
        t_ours,
        "per-arm Python/NumPy step with the same continuous-collision rule "
        f"(arm_env.reference.step); ratio at {ratio_at} arms",
        args.device,
        arms_for_ratio=ratio_at,
        arm_steps_per_second=rates,
        baseline_arm_steps_per_second=1.0 / t_base,
        peak_memory_mb=memory,
        blocked_agreement=agreement,
        contact_tolerance=sim.params.contact_tolerance,
        collision=sim.obstacles.method,
    )


if __name__ == "__main__":
    main()
