"""Limit cycles: periodic orbits by shooting, their Floquet multipliers, and their branches.

A periodic orbit of x' = f(x, lam) is a zero of the shooting function

    G(x0, T) = (phi_T(x0, lam) - x0) / s                       (n equations)
    c . (x0 - x_ref) / s = 0                                   (phase condition: a section)

with phi the flow, s a diagonal scaling of the state and c = f(x_ref) / s the scaled
velocity at a reference point (the previous orbit's start, so the condition is the
hyperplane through it across the flow: a Poincare section that moves with the branch).
Newton (a chord method on the previous orbit's Jacobian, renewed by forward differences of
the flow when it stalls) solves it; at the converged orbit the monodromy matrix
M = d phi_T / d x0 is taken by central differences (truncation O(delta^2)), and gives the
Floquet multipliers (its eigenvalues), the tangent of the branch and the next chord.  One
multiplier is 1 (the direction f(x0) along the orbit); the orbit is stable when all others lie
inside the unit circle by more than the differences resolve (UNIT_TOL).  No saltation
matrices: the finite differences of the flow cross the events (separation, recontact, stick,
slip) as the compiled solver locates them, which is exact while the perturbed orbits keep
the same sequence of events; at a grazing or a stick onset the flow is not differentiable
and the multipliers there are only indicative (those points are labelled).

Continuation: pseudo-arclength in u = (x0 / s, T / T_ref, (lam - lo) / (hi - lo)), with the
tangent the null vector of the (n + 1) x (n + 2) Jacobian of G, a predictor along it, a
Newton corrector on [G = 0, t . (u - u_k) = ds], and a step that grows after easy corrections
and halves after failed ones.  The state scale s is one length per orbit (its size) times
fixed physical units (for the brake: m for x1..x3, m/rad for theta via the contact lever,
and those over the orbit's angular frequency for the velocities), updated between steps,
so that a step is a fixed fraction of the orbit's size and of the parameter range.

Everything is generic over a `FlowSystem` (a flow and a vector field), so that the method is
checked on normal forms with known orbits (tests/test_orbits.py) before the brake model;
`brake_system` builds the brake's from the compiled core (`_core.integrate`, with its events).
Labels along a branch: hopf (the start at a Hopf point, or where a branch shrinks back to an
equilibrium), and the special points located by root finding between the two steps that
bracket them (squeal/orbits/special.py), each an extra orbit flagged `refined`: fold (the
parameter turns while a real multiplier passes +1), period_doubling (a multiplier crosses -1),
neimark_sacker (a complex pair crosses |mu| = 1), grazing (min d_r reaches 0: separation
begins), stick_onset / stick_end (sticking begins / ends along the branch: the exact model's
friction margin at the arrivals at v_r = 0, or with tanh |v_r| < 3/epsilon somewhere), reversal
(the slip first turns backwards after an arrival).  `neutral_grazing`: the amplitude at which
the neutral family of the linearised model at an onset grazes (the critical eigenvector and the
static gap).
"""

from .brake import Branches, brake_system, continue_orbits, find_orbit, neutral_grazing, settled_orbit_guess
from .branch import BranchInfo, Continuation, continue_branch, hopf_start
from .shooting import LABELS, FlowSystem, Orbit, OrbitError, shoot

__all__ = [
    "Branches",
    "Continuation",
    "brake_system",
    "continue_orbits",
    "find_orbit",
    "neutral_grazing",
    "settled_orbit_guess",
    "BranchInfo",
    "continue_branch",
    "hopf_start",
    "LABELS",
    "FlowSystem",
    "Orbit",
    "OrbitError",
    "shoot",
]
