"""A query attack on what the SLAM publishes (issue 31 §3): Square Attack (Andriushchenko et al., ECCV 2020), L-inf.

Threat model: the attacker sees, per frame, only what a SLAM publishes (its tracking state and the number of map
points it tracked) and may query it: submit a candidate frame and read those two numbers back, without the frame
being kept (an attacker holding a replica of the running SLAM, the strongest score-based black box). No gradient,
no weights, no features: :class:`SquareAttack` calls only ``probe(rgb) -> (state, tracked)``.

Per frame, with ``queries`` probes at most: start from vertical stripes of +-eps (a random sign per column and
channel, the paper's initialisation); then repeatedly redraw one random square window of the perturbation to
+-eps (one sign per channel inside it) and keep the change when the score does not get worse. The score is the
number of tracked map points, and a LOST frame scores below every tracked one: the search stops at the first
candidate the SLAM loses. The window's share of the frame follows the paper's schedule (``p_init`` halved at fixed
fractions of the budget), rescaled to this budget as the paper rescales it to 10 000 queries.

Where the answer carries nothing to search on, the search says nothing more than the SLAM would: a SLAM already
LOST answers LOST to the first candidate (the frame counts as lost, one probe spent), and a frame that initialises
the map tracks no points whatever the candidate (ties are accepted, so the budget is a random walk there).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from advslam.attacks.checks import check_eps
from advslam.errors import AttackError

#: Probes per frame when none is given.
DEFAULT_QUERIES = 20
#: The paper's schedule: p is halved after these iterations of a 10 000-query budget.
_HALVINGS = (10, 50, 200, 500, 1000, 2000, 4000, 6000, 8000)

Probe = Callable[[np.ndarray], tuple[str, int]]


def score(state: str, tracked: int) -> float:
    """What the attack minimises: the tracked map points, a LOST frame below every tracked one."""
    return -1.0 if state == "LOST" else float(tracked)


class SquareAttack:
    """``SquareAttack(eps, queries)(rgb, seed, probe) -> delta`` (float32 HxWx3 in [-eps, eps]); ``last`` keeps the
    probes, the best score and whether the frame was lost, for the run's statistics."""

    def __init__(self, eps: float, queries: int | None = None, p_init: float = 0.05):
        self.eps = check_eps(eps)
        q = DEFAULT_QUERIES if queries is None else queries
        if isinstance(q, bool) or not isinstance(q, (int, np.integer)) or q < 1:
            raise AttackError(f"queries={queries!r}: give a whole number of probes per frame >= 1")
        if not 0 < p_init <= 1:
            raise AttackError(f"p_init={p_init!r} must be in (0, 1]")
        self.queries, self.p_init = int(q), float(p_init)
        self.last: dict = {}

    def params(self) -> dict:
        return {"eps": self.eps, "queries": self.queries, "p_init": self.p_init}

    def _p(self, i: int) -> float:
        """The window's share of the frame at iteration ``i`` of ``queries`` (the paper's schedule, rescaled)."""
        t = i * 10000 / self.queries
        return self.p_init / 2 ** sum(t > h for h in _HALVINGS)

    def __call__(self, rgb: np.ndarray, seed: int, probe: Probe) -> np.ndarray:
        from advslam.attacks.apply import apply_perturbation

        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise AttackError(f"expected a uint8 HxWx3 frame, got {rgb.dtype} {rgb.shape}")
        rng = np.random.default_rng(seed)
        h, w, _ = rgb.shape
        eps = np.float32(self.eps)
        delta = (rng.choice([-1, 1], size=(1, w, 3)).astype(np.float32) * eps).repeat(h, axis=0)
        best = score(*probe(apply_perturbation(rgb, delta)))
        used, draws = 1, 0
        while used < self.queries and best >= 0 and draws < 10 * self.queries:
            draws += 1
            side = int(max(1, min(h, w, round(np.sqrt(self._p(used) * h * w)))))
            y, x = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
            cand = delta.copy()
            cand[y:y + side, x:x + side] = rng.choice([-1, 1], size=(1, 1, 3)).astype(np.float32) * eps
            if np.array_equal(cand, delta):  # the same signs drawn: no probe spent on an unchanged frame
                continue
            s = score(*probe(apply_perturbation(rgb, cand)))
            used += 1
            if s <= best:
                delta, best = cand, s
        self.last = {"queries_used": used, "best_score": best, "lost": best < 0}
        return delta
