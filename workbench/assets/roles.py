"""Body roles of a humanoid skeleton's joints from its shape, whatever the joints are called.

:func:`workbench.assets.motions.find_roles` knows the names of the MakeHuman rigs, of
Mixamo, of Unreal's mannequin and of CMU mocap. A rig named otherwise (Khronos'
CesiumMan: ``leg_joint_L_1``, ``Skeleton_arm_joint_R__2_``) is recognised here from
its hierarchy and rest pose instead:

* the feet are the two lowest leaves of the hierarchy on different branches, and the
  pelvis is their lowest common ancestor (or, where the spine hangs from a joint above
  it, that joint);
* the two hands are the leaves of the rest of the pelvis' subtree farthest apart across
  the body, the chest is their common ancestor, and the head the highest leaf above
  the chest off the arms (the head joint is where that chain parts for the jaw and eyes);
* on each limb's chain, the hip (shoulder), knee (elbow) and ankle (wrist) are the three
  joints whose two segments best match a body's proportions (the wrist of a hand with
  fingers is where they branch): thigh and shank 0.245 and
  0.246 of the height, upper arm and forearm 0.186 and 0.146 (Winter, *Biomechanics and
  Motor Control of Human Movement*, 4th ed. 2009, fig. 4.1), each compared by the log of
  its ratio, so that a twist joint or a finger loses to the real joint, and a shoulder
  half the shoulders' width (0.129 of the height) out from the chest, so that a
  clavicle, which starts near the spine, does too;
* left is ``up x forward``, forward being the way the toes point (the feet's last
  segments); a rig without toe joints is told apart by ``L`` / ``Left`` / ``R`` /
  ``Right`` in its joint names.

The rest pose must stand upright along +y with the arms away from the head (an A- or
T-pose), as every rig this package reads does. A skeleton that lies along another axis
(MakeHuman 1.0's BVH files stand along +z) is turned upright by :func:`upright_turn`.
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import WorkbenchError
from ..model import Motion, Skeleton
from ..skinning import joint_positions, turned_motion

__all__ = ["structural_roles", "upright_turn", "LIMB_PROPORTIONS", "SHOULDER_OFFSET"]

#: segment lengths in fractions of the body height (Winter 2009, fig. 4.1): the
#: proximal segment (hip -> knee, shoulder -> elbow) and the distal one (knee -> ankle,
#: elbow -> wrist)
LIMB_PROPORTIONS = {"leg": (0.245, 0.246), "arm": (0.186, 0.146)}
#: a shoulder joint's horizontal distance from the chest joint, half the shoulders' width (0.259 of the
#: height, Winter 2009, fig. 4.1)
SHOULDER_OFFSET = 0.129

_UP = np.array([0.0, 1.0, 0.0])


def structural_roles(skeleton: Skeleton) -> dict:
    """Map body roles to joint indices from the skeleton's hierarchy and rest pose.

    Parameters
    ----------
    skeleton : Skeleton
        A humanoid rig in an upright rest pose (+y up), arms away from the head.

    Returns
    -------
    dict of str to int
        The roles of :func:`workbench.assets.motions.find_roles` (``"pelvis"``,
        ``"spine_low"``, ``"spine_mid"``, ``"spine_high"``, ``"neck"``, ``"head"``,
        ``"upper_leg.L"``, ``"lower_leg.L"``, ``"foot.L"``, ``"upper_arm.L"``,
        ``"lower_arm.L"``, ``"hand.L"`` and the same ``.R``) to joint indices; a role
        whose chain is too short (no joint between the pelvis and the chest, say) is
        absent. End sites never get a role.

    Raises
    ------
    WorkbenchError
        The hierarchy has no two feet, no upper body, no two hands, or a limb chain
        with fewer than three joints; or left cannot be told from right.

    Examples
    --------
    >>> from workbench.model import Skeleton
    >>> names = list("abcdefghijklmnopq")
    >>> parents = [-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 9, 13, 14, 9]
    >>> offsets = [[0, 9, 0], [1, 0, 0], [0, -4, 0], [0, -4, 0], [0, -1, 1],       # left leg, toe forward (+z)
    ...            [-1, 0, 0], [0, -4, 0], [0, -4, 0], [0, -1, 1],                 # right leg
    ...            [0, 4, 0], [2, 0, 0], [3, 0, 0], [2.5, 0, 0],                   # spine, left arm
    ...            [-2, 0, 0], [-3, 0, 0], [-2.5, 0, 0], [0, 3, 0]]                # right arm, head
    >>> r = structural_roles(Skeleton(names, parents, offsets))
    >>> [names[r[k]] for k in ("pelvis", "upper_leg.L", "lower_leg.L", "foot.L", "upper_arm.L", "hand.R", "head")]
    ['a', 'b', 'c', 'd', 'k', 'p', 'q']
    """
    P = joint_positions(skeleton)
    parents = skeleton.parents
    J = skeleton.n_joints
    children = [[] for _ in range(J)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    leaves = [j for j in range(J) if not children[j]]
    extent = np.ptp(P, axis=0)
    height = float(extent[1])
    if J < 3 or height <= 0:
        raise WorkbenchError(f"structural roles: a skeleton of {J} joints spanning {height:g} in y is no body")
    if height < 0.5 * float(extent.max()):
        raise WorkbenchError(f"structural roles: the rest pose does not stand along +y (extent x, y, z "
                             f"{extent[0]:.3g}, {extent[1]:.3g}, {extent[2]:.3g})")

    def chain(j: int) -> list:
        """Root -> j."""
        out = [j]
        while parents[out[-1]] >= 0:
            out.append(int(parents[out[-1]]))
        return out[::-1]

    def common(a: int, b: int) -> int:
        ca, cb = chain(a), chain(b)
        if ca[0] != cb[0]:
            return -1
        k = 0
        while k < min(len(ca), len(cb)) and ca[k] == cb[k]:
            k += 1
        return ca[k - 1]

    def subtree(j: int) -> set:
        return _subtree(children, j)

    def limb_joints(base: int, tip: int) -> int:
        """The joints below `base` on the way to `tip`, end sites not counted."""
        path = chain(tip)
        return sum(not skeleton.end_sites[j] for j in path[path.index(base) + 1:])

    # the feet: the lowest pair of leaves whose branches part more than a fifth of the height above
    # them (another toe of the same foot parts near the floor) and hold a hip, a knee and an ankle
    # each (a marker on the floor under the root holds none)
    by_height = sorted(leaves, key=lambda j: (P[j, 1], j))
    feet = None
    for f1 in by_height:
        for f2 in by_height:
            if f2 == f1 or P[f2, 1] < P[f1, 1] or (P[f2, 1] == P[f1, 1] and f2 < f1):
                continue
            c = common(f1, f2)
            if c >= 0 and min(P[c, 1] - P[f1, 1], P[c, 1] - P[f2, 1]) > 0.2 * height \
                    and limb_joints(c, f1) >= 3 and limb_joints(c, f2) >= 3:
                feet = (f1, f2)
                break
        if feet is not None:
            break
    if feet is None:
        raise WorkbenchError("structural roles: no two feet (leaves near the floor on branches that part above "
                             "the knees, each with a hip, a knee and an ankle); the skeleton is not a "
                             "recognisable humanoid")
    f1, f2 = feet
    pelvis = common(f1, f2)
    # where the spine hangs from a joint above the legs' (MakeHuman's old Root -> Hips, Root -> Spine1),
    # the pelvis is that joint, the one that carries the whole body
    while True:
        leg_sets = [subtree(_branch(pelvis, f, parents)) for f in (f1, f2)]
        body = subtree(pelvis)
        upper = [j for j in leaves if j in body and not any(j in s for s in leg_sets)]
        if upper or parents[pelvis] < 0:
            break
        pelvis = int(parents[pelvis])
    if not upper:
        raise WorkbenchError(f"structural roles: the skeleton has nothing above the legs' joint "
                             f"{skeleton.names[common(f1, f2)]!r}")
    # the hands: the two leaves farthest apart across the body (fingertips), on two branches of a
    # joint above the pelvis whose third branch holds the head (the highest leaf), so that neither a
    # head nor a tail passes for a hand; a rig without a head joint is searched without that rule
    flat = P[:, [0, 2]]
    top = max(upper, key=lambda j: (P[j, 1], -j))
    above_top = set(chain(top))                      # the joints whose subtree holds the head
    pairs = sorted(((a, b) for a in upper for b in upper if a < b),
                   key=lambda ab: (-np.linalg.norm(flat[ab[0]] - flat[ab[1]]), ab[0], ab[1]))

    def arms_of(a: int, b: int, head: int | None):
        c = common(a, b)
        if c < 0 or c in (a, b) or P[c, 1] <= P[pelvis, 1]:
            return None
        if head is not None:
            if head in (a, b) or c not in above_top:
                return None
            branches = {_branch(c, a, parents), _branch(c, b, parents)}
            if len(branches) < 2 or _branch(c, head, parents) in branches:
                return None
        return c

    found = next(((a, b, c) for a, b in pairs if (c := arms_of(a, b, top)) is not None), None)
    if found is None:
        found = next(((a, b, c) for a, b in pairs if (c := arms_of(a, b, None)) is not None), None)
    if found is None:
        raise WorkbenchError("structural roles: no two arms branching from one joint above the pelvis; the rest "
                             "pose must stand upright (+y) with the arms away from the body")
    h1, h2, chest = found
    arm_sets = [subtree(_branch(chest, h, parents)) for h in (h1, h2)]
    above = subtree(chest)
    heads = [j for j in upper if j in above and not any(j in s for s in arm_sets)]
    head_leaf = max(heads, key=lambda j: (P[j, 1], -j)) if heads else None

    limbs = {}
    for kind, base, tips in (("leg", pelvis, (f1, f2)), ("arm", chest, (h1, h2))):
        for tip in tips:
            path = chain(tip)
            path = path[path.index(base) + 1:]
            limbs[tip] = (kind, _proximal_middle_distal(path, P, height, kind, skeleton, base))

    left = _left(skeleton, P, limbs, (f1, f2), pelvis, children)
    roles = {"pelvis": pelvis}
    for tip, (kind, (a, b, c)) in limbs.items():
        anchor = pelvis if kind == "leg" else chest
        side = "L" if (P[a] - P[anchor]) @ left > 0 else "R"
        names = ("upper_leg", "lower_leg", "foot") if kind == "leg" else ("upper_arm", "lower_arm", "hand")
        for role, j in zip(names, (a, b, c)):
            roles[f"{role}.{side}"] = j
    for kind in ("leg", "arm"):
        sides = {roles.get(f"upper_{kind}.L"), roles.get(f"upper_{kind}.R")}
        if None in sides or len(sides) != 2:
            raise WorkbenchError(f"structural roles: both {kind}s lie on one side of the body; cannot tell left "
                                 "from right")
    spine = chain(chest)
    spine = [j for j in spine[spine.index(pelvis) + 1:] if not skeleton.end_sites[j]]
    if spine:
        roles["spine_low"], roles["spine_mid"], roles["spine_high"] = spine[0], spine[len(spine) // 2], spine[-1]
    neck = chain(head_leaf) if head_leaf is not None else [chest]
    neck = [j for j in neck[neck.index(chest) + 1:] if not skeleton.end_sites[j]]
    if neck:
        # the head: where the chain to the top parts (jaw, eyes) or, unbranched, its last joint
        forks = [j for j in neck[1:] if sum(not skeleton.end_sites[c] for c in children[j]) > 1]
        roles["neck"], roles["head"] = neck[0], (forks[0] if forks else neck[-1])
    return roles


def _subtree(children: list, j: int) -> set:
    """`j` and every joint below it (`children[k]`: the children of joint `k`)."""
    out, stack = set(), [j]
    while stack:
        k = stack.pop()
        out.add(k)
        stack.extend(children[k])
    return out


def _branch(base: int, tip: int, parents: np.ndarray) -> int:
    """The child of `base` on the way to `tip`."""
    j = tip
    while parents[j] != base:
        j = int(parents[j])
    return j


def _proximal_middle_distal(path: list, P: np.ndarray, height: float, kind: str, skeleton: Skeleton,
                            base: int) -> tuple:
    """``(hip, knee, ankle)`` or ``(shoulder, elbow, wrist)`` on `path` (base's child -> leaf): the three joints,
    in order, whose two segments best match :data:`LIMB_PROPORTIONS`; end sites excluded."""
    path = [j for j in path if not skeleton.end_sites[j]]
    if len(path) < 3:
        raise WorkbenchError(f"structural roles: the {kind} ending at {skeleton.names[path[-1]] if path else '?'!r} "
                             f"has {len(path)} joints; hip, knee and ankle (shoulder, elbow, wrist) need 3")
    near, far = LIMB_PROPORTIONS[kind]
    n = len(path)
    distal = range(2, n)
    if kind == "arm":
        # a hand with fingers: the wrist is the last joint where two or more chains part (the fingers; a
        # twist bone beside the forearm is a single joint, not a chain)
        forks = [m for m in range(2, n) if sum(len(skeleton.children(c)) > 0 for c in skeleton.children(path[m])) > 1]
        if forks:
            distal = forks[-1:]
    best, best_score = None, np.inf
    for i in range(n - 2):                           # nearer the root first: a tie keeps the parent, which
        for k in range(i + 1, n - 1):                # moves its zero-length child too
            for m in (m for m in distal if m > k):
                a, b, c = path[i], path[k], path[m]
                d1, d2 = np.linalg.norm(P[b] - P[a]), np.linalg.norm(P[c] - P[b])
                if d1 <= 0 or d2 <= 0:
                    continue
                score = abs(np.log(d1 / (near * height))) + abs(np.log(d2 / (far * height)))
                if kind == "arm":                    # a shoulder stands out of the trunk, a clavicle starts in it
                    out = np.linalg.norm(P[a, [0, 2]] - P[base, [0, 2]])
                    score += abs(np.log(max(out, 1e-3 * height) / (SHOULDER_OFFSET * height)))
                if score < best_score - 1e-9:
                    best, best_score = (a, b, c), score
    if best is None:
        raise WorkbenchError(f"structural roles: the {kind} ending at {skeleton.names[path[-1]]!r} has no two "
                             "segments of non-zero length")
    return best


_LEFT_TOKENS, _RIGHT_TOKENS = {"l", "left", "lft", "lt"}, {"r", "right", "rt", "rgt"}


def _side_of_name(name: str) -> int:
    """+1 for a left name, -1 for a right one, 0 for neither: ``leg_joint_L_1``, ``LeftUpLeg``, ``thigh.R``."""
    tokens = {t.lower() for t in re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+", name)}
    tokens |= {t.lower() for t in re.split(r"[^A-Za-z0-9]+", name) if t}
    left, right = bool(tokens & _LEFT_TOKENS), bool(tokens & _RIGHT_TOKENS)
    return int(left) - int(right)


def _left(skeleton: Skeleton, P: np.ndarray, limbs: dict, feet: tuple, pelvis: int, children: list) -> np.ndarray:
    """``(3,)``: the body's left, ``up x forward`` with forward the toes' way, else from the names."""
    toes = []
    for f in feet:
        _, (_, _, ankle) = limbs[f]
        # the leaf of the foot farthest from the ankle across the floor: the toes reach farther than a heel
        ends = sorted(j for j in _subtree(children, ankle) if not children[j])
        d = P[ends] - P[ankle]
        d = d - np.outer(d @ _UP, _UP)
        toes.append(d[int(np.argmax(np.linalg.norm(d, axis=1)))])
    forward = np.sum(toes, axis=0)
    size = float(np.ptp(P[:, 1]))
    if all(np.linalg.norm(t) > 0.02 * size for t in toes) and np.linalg.norm(forward) > 0.02 * size:
        forward = forward / np.linalg.norm(forward)
        return np.cross(_UP, forward)
    # no toes: the sides the names give, if they agree
    votes = []
    for f in feet:
        kind, (hip, knee, ankle) = limbs[f]
        side = sum(_side_of_name(skeleton.names[j]) for j in (hip, knee, ankle))
        if side:
            across = P[hip] - P[pelvis]
            votes.append(np.sign(side) * (across - _UP * (across @ _UP)))
    if len(votes) == 2 and np.linalg.norm(votes[0] + votes[1]) > 0:
        lateral = votes[0] + votes[1]
        return lateral / np.linalg.norm(lateral)
    raise WorkbenchError("structural roles: the feet have no toe joints and the joint names do not say left and "
                         "right; cannot tell left from right")


#: the quarter and half turns that take +y, +z, -z, +x, -x, -y onto +y
_UPRIGHT_TURNS = {
    "+y": np.eye(3),
    "+z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "-z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "+x": np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),
    "-x": np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]),
    "-y": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),
}


def upright_turn(skeleton: Skeleton, *, roles: dict | None = None) -> tuple[str, np.ndarray]:
    """The axis a skeleton stands along, and the rotation that stands it along +y.

    With `roles` (the parts its joint names give: pelvis, feet, head ...), the axis is the
    one the body's line from the feet up (to the head, the neck, the chest or the pelvis,
    the first it has) runs along most. Without, the skeleton stands along +y if
    :func:`structural_roles` finds a body in it as it is; otherwise each other axis is
    tried (the skeleton turned so that it points up) and the one where a body is found is
    the answer.

    Parameters
    ----------
    skeleton : Skeleton
    roles : dict of str to int, keyword-only, optional
        Role to joint index, with ``foot.L``, ``foot.R`` (or the lower legs) and one of
        ``head``, ``neck``, ``spine_high``, ``pelvis``.

    Returns
    -------
    axis : str
        ``"+y"``, ``"+z"``, ``"-z"``, ``"+x"``, ``"-x"`` or ``"-y"``.
    Q : (3, 3) float64
        The rotation taking `axis` onto +y: ``joint_positions(turned) = joint_positions(skeleton) @ Q.T``.

    Raises
    ------
    WorkbenchError
        `roles` lack the feet or a joint above them, or, without `roles`, no axis, or
        more than one, shows a body.

    Examples
    --------
    >>> from workbench.model import Skeleton
    >>> parents = [-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 9, 13, 14, 9]
    >>> offsets = np.array([[0, 9, 0], [1, 0, 0], [0, -4, 0], [0, -4, 0], [0, -1, 1],
    ...                     [-1, 0, 0], [0, -4, 0], [0, -4, 0], [0, -1, 1], [0, 4, 0], [2, 0, 0], [3, 0, 0],
    ...                     [2.5, 0, 0], [-2, 0, 0], [-3, 0, 0], [-2.5, 0, 0], [0, 3, 0]], dtype=float)
    >>> lying = Skeleton(list("abcdefghijklmnopq"), parents, offsets[:, [0, 2, 1]] * [1, -1, 1])   # y -> +z
    >>> axis, Q = upright_turn(lying)
    >>> axis, Q.astype(int).tolist()
    ('+z', [[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    >>> upright_turn(lying, roles={"foot.L": 3, "foot.R": 7, "head": 16})[0]
    '+z'
    """
    P = joint_positions(skeleton)
    if roles is not None:
        feet = [roles.get(f"foot.{s}", roles.get(f"lower_leg.{s}")) for s in "LR"]
        top = next((roles[r] for r in ("head", "neck", "spine_high", "pelvis") if r in roles), None)
        if None in feet or top is None:
            raise WorkbenchError("upright: the roles need both feet (or lower legs) and a head, neck, chest or "
                                 "pelvis")
        v = P[top] - P[feet].mean(axis=0)
        k = int(np.argmax(np.abs(v)))
        axis = ("+" if v[k] > 0 else "-") + "xyz"[k]
        return axis, _UPRIGHT_TURNS[axis].copy()
    found = []
    for axis, Q in _UPRIGHT_TURNS.items():
        turned, _ = turned_motion(skeleton, Motion.rest(skeleton), Q)
        try:
            structural_roles(turned)
        except WorkbenchError:
            continue
        if axis == "+y":
            return axis, Q.copy()                     # standing as it is: nothing else is tried
        found.append((axis, Q.copy()))
    if len(found) != 1:
        extent = np.ptp(P, axis=0)
        raise WorkbenchError(f"upright: no body stands along +y in the skeleton (extent x, y, z {extent[0]:.3g}, "
                             f"{extent[1]:.3g}, {extent[2]:.3g}), and "
                             + ("no other axis shows one" if not found else
                                f"{' and '.join(a for a, _ in found)} all show one"))
    return found[0]
