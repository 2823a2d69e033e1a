"""The attack grids the study's notebooks run: one function per notebook cell that lists its runs.

Each returns ``run name -> AttackConfig`` in the order the notebook's table shows them. The notebook calls it to
run the grid, and ``advslam batch --dry-run`` (:mod:`advslam.batch.plan`) calls the same function to count the
runs, frames and gradients a job needs before anything runs: one owner for what each notebook runs.
"""

from __future__ import annotations

from collections.abc import Sequence

from advslam.attacks.config import AttackConfig
from advslam.study.notebook import RANDOM_SURROGATE, resolve_surrogate, surrogate_name

Grid = dict[str, AttackConfig]


def quickstart(surrogate: str, eps: float, resolution: str) -> Grid:
    """00: the clean run, FGSM and one noise control at one budget."""
    return {"baseline": AttackConfig(),
            f"fgsm eps={eps:g}": AttackConfig(method="fgsm", surrogate=surrogate, eps=eps, resolution=resolution),
            f"noise eps={eps:g}": AttackConfig(method="noise", eps=eps, seed=0)}


def all_frames(surrogate: str, eps_list: Sequence[float], noise_seeds: Sequence[int], random_eps: Sequence[float],
               resolution: str) -> Grid:
    """02: FGSM at every budget beside its noise seeds, and the random-weights surrogate at ``random_eps``."""
    grid = {"baseline": AttackConfig()}
    for eps in eps_list:
        grid[f"fgsm {eps:g}"] = AttackConfig(method="fgsm", surrogate=surrogate, eps=eps, resolution=resolution)
        for s in noise_seeds:
            grid[f"noise {eps:g} s{s}"] = AttackConfig(method="noise", eps=eps, seed=s)
    for eps in random_eps:
        grid[f"fgsm-random {eps:g}"] = AttackConfig(method="fgsm", surrogate=RANDOM_SURROGATE, eps=eps,
                                                    resolution=resolution)
    return grid


def rate(surrogate: str, eps: float, rates: Sequence[str], noise_seeds: Sequence[int], resolution: str) -> Grid:
    """03: FGSM on every F-th frame for each rate, beside noise on the same frames."""
    grid = {"baseline": AttackConfig()}
    for r in rates:
        grid[f"fgsm F={r}"] = AttackConfig(method="fgsm", surrogate=surrogate, eps=eps, resolution=resolution,
                                           schedule="rate", rate=r)
        for s in noise_seeds:
            grid[f"noise F={r} s{s}"] = AttackConfig(method="noise", eps=eps, seed=s, schedule="rate", rate=r)
    return grid


def time_adaptive(surrogate: str, eps: float, signal: str, window: int | None, noise_seeds: Sequence[int],
                  resolution: str) -> Grid:
    """04, first stage: FGSM and noise on the frames after a slow one."""
    grid = {"baseline": AttackConfig(),
            "fgsm time": AttackConfig(method="fgsm", surrogate=surrogate, eps=eps, resolution=resolution,
                                      schedule="time", signal=signal, window=window)}
    for s in noise_seeds:
        grid[f"noise time s{s}"] = AttackConfig(method="noise", eps=eps, seed=s, schedule="time", signal=signal,
                                                window=window)
    return grid


def time_controls(surrogate: str, eps: float, count: int, seeds: Sequence[int], resolution: str) -> Grid:
    """04, the schedule control: the same FGSM on ``count`` frames drawn at random, once per seed."""
    grid = {"baseline": AttackConfig()}
    for s in seeds:
        grid[f"fgsm random s{s}"] = AttackConfig(method="fgsm", surrogate=surrogate, eps=eps, resolution=resolution,
                                                 schedule="random", count=count, seed=s)
    return grid


def spatial(surrogate: str, eps: float, detector: str, noise_seeds: Sequence[int], resolution: str) -> Grid:
    """05: FGSM inside the detector's boxes, noise in them, and the same FGSM in boxes moved at random."""
    grid = {"baseline": AttackConfig(),
            "fgsm spatial": AttackConfig(method="fgsm", surrogate=surrogate, eps=eps, resolution=resolution,
                                         schedule="spatial", detector=detector)}
    for s in noise_seeds:
        grid[f"noise spatial s{s}"] = AttackConfig(method="noise", eps=eps, seed=s, schedule="spatial",
                                                   detector=detector)
    for s in noise_seeds:
        grid[f"fgsm spatial-random s{s}"] = AttackConfig(method="fgsm", surrogate=surrogate, eps=eps,
                                                         resolution=resolution, schedule="spatial-random",
                                                         detector=detector, seed=s)
    return grid


def targeted(surrogate: str, eps_list: Sequence[float], steps: int, target_seeds: Sequence[int],
             noise_seeds: Sequence[int], resolution: str) -> Grid:
    """07: targeted PGD (a random label per frame, one draw per target seed) beside noise, at every budget."""
    grid = {"baseline": AttackConfig()}
    for eps in eps_list:
        for s in target_seeds:  # the label drawn per frame is the attack's randomness: a CI over label draws
            grid[f"pgd-targeted {eps:g} s{s}"] = AttackConfig(method="pgd", surrogate=surrogate, eps=eps,
                                                              targeted=True, steps=steps, seed=s,
                                                              resolution=resolution)
        for s in noise_seeds:
            grid[f"noise {eps:g} s{s}"] = AttackConfig(method="noise", eps=eps, seed=s)
    return grid


def depth_budgets(modality: str, depth_sigmas: Sequence[float]) -> list[float | None]:
    """08: the depth budgets (Kinect sigmas) a modality is run at: none for RGB, every one for depth, the
    largest for RGB-D."""
    return {"rgb": [None], "depth": list(depth_sigmas), "rgbd": [max(depth_sigmas)]}[modality]


def depth(surrogate: str, eps: float, modalities: Sequence[str], depth_sigmas: Sequence[float],
          noise_seeds: Sequence[int], resolution: str) -> Grid:
    """08: FGSM on the RGB, the depth or both channels, beside noise of the same budgets."""
    grid = {"baseline": AttackConfig()}
    for m in modalities:
        for k in depth_budgets(m, depth_sigmas):
            tag = m if k is None else f"{m} {k:g}sigma"
            grid[f"fgsm {tag}"] = AttackConfig(method="fgsm", surrogate=surrogate, eps=eps, resolution=resolution,
                                               modality=m, depth_sigma=k)
            for s in noise_seeds:
                grid[f"noise {tag} s{s}"] = AttackConfig(method="noise", eps=eps, seed=s, modality=m, depth_sigma=k)
    return grid


def transfer(surrogates: Sequence[str], eps: float, noise_seeds: Sequence[int], resolution: str) -> Grid:
    """09, one front end's row: FGSM from every surrogate (``default``, ``random`` or a spec) beside noise."""
    grid = {"baseline": AttackConfig()}
    for s in surrogates:
        spec = resolve_surrogate(s)
        grid[f"fgsm {surrogate_name(spec)}"] = AttackConfig(method="fgsm", surrogate=spec, eps=eps,
                                                            resolution=resolution)
    for s in noise_seeds:
        grid[f"noise s{s}"] = AttackConfig(method="noise", eps=eps, seed=s)
    return grid
