"""Limit cycles: periodic orbits by shooting, their Floquet multipliers, and their branches.

A periodic orbit of x' = f(x, lam) is a zero of the shooting function

    G(x0, T) = (phi_T(x0, lam) - x0) / s                       (n equations)
    c . (x0 - x_ref) / s = 0                                   (phase condition: a section)

with phi the flow, s a diagonal scaling of the state and c = f(x_ref) / s the scaled
velocity at a reference point (the previous orbit's start, so the condition is the
hyperplane through it across the flow: a Poincare section that moves with the branch).
Newton (a chord method on the previous orbit's Jacobian, renewed when it stalls: from the
variational flow below, or from forward differences of the flow) solves it.  At the converged orbit the monodromy matrix
M = d phi_T / d x0 gives the Floquet multipliers (its eigenvalues), the tangent of the branch
and the next chord.  For a hybrid system (the brake: contact, separation, stick, slip and
friction reversal) it is the product of the variational flow between the events and a
saltation matrix at each (monodromy "saltation", `saltation.py`):

    S = DR + (f+ - DR f-) n^T / (n . f-)

with n the gradient of the event function, f- and f+ the vector fields before and after the
event and DR the Jacobian of the state's jump (the identity; at a stick the projection onto
the sliding manifold v_r = 0, which makes S rank-deficient: the multiplier a stick collapses
is exactly 0).  The brake's is compiled (`squeal.transient.core.integrate_variational`: the
Runge-Kutta map of each step applied to the variational equation, the step size controlling
its error too), exact to the integration's accuracy across every event; central differences
of the flow ("central", truncation O(delta^2)) serve systems without a variational flow and
as a check: exact only while the perturbed orbits keep the same events, and across a stick
they read the trivial multiplier to ~1e-4 (0.99996 on the stick-slip orbit at v0 = 4.1 m/s,
where the variational product reads 1 within 1e-6 and the collapsed one below 1e-6:
tests/test_saltation.py).  One multiplier
is 1 (the direction f(x0) along the orbit); the orbit is stable when all others lie inside
the unit circle by more than UNIT_TOL.  At a grazing (d_r' = 0 at the separation) n . f-
vanishes and the monodromy is unbounded (where it is not finite, differences are taken
instead): the multipliers of a grazing or a stick onset are only indicative (those points are
labelled).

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
