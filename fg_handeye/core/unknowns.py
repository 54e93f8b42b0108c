"""The joint layout of the unknowns: the one place where their order and sizes are decided.

Each part of the model declares its parameters once (the hand-eye pose, the camera's
intrinsics, its lens, the target); :func:`joint_layout` stacks them into the order of every joint
covariance, Jacobian column and information matrix.  No other module writes an index literal:
they ask a :class:`Layout` for a block's slice or a parameter's index.

Units: the hand-eye is GTSAM's Pose3 tangent ``[rx, ry, rz, tx, ty, tz]`` (rad, m; right
perturbation ``T_true = T_hat Exp(xi)``), intrinsics in px, lens coefficients unitless, the
point in m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: the hand-eye pose's tangent, GTSAM order
HAND_EYE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")
#: the pinhole intrinsics, in the order of every intrinsics covariance
INTRINSICS_NAMES = ("fx", "fy", "skew", "cx", "cy")
#: the fixed point's coordinates
POINT_NAMES = ("px", "py", "pz")
#: a board's pose (``w_T_target``) tangent, GTSAM order
TARGET_NAMES = ("trx", "try", "trz", "ttx", "tty", "ttz")


@dataclass(frozen=True)
class Block:
    """One unknown of the model: its name, its parameters' names and the kind of each
    (``rotation``, ``translation``, ``pixel``, ``coefficient``, ``position``) for units."""

    name: str
    names: tuple[str, ...]
    kinds: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class Layout:
    """Blocks in order; slices and indices of the stacked vector."""

    blocks: tuple[Block, ...]

    @property
    def size(self) -> int:
        return sum(b.size for b in self.blocks)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for b in self.blocks for n in b.names)

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(k for b in self.blocks for k in b.kinds)

    def has(self, block: str) -> bool:
        return any(b.name == block for b in self.blocks)

    def block(self, name: str) -> Block:
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(name)

    def slice(self, block: str) -> slice:
        """Where ``block`` sits in the stacked vector (an empty slice where it is absent)."""
        start = 0
        for b in self.blocks:
            if b.name == block:
                return slice(start, start + b.size)
            start += b.size
        return slice(start, start)

    def indices(self, block: str) -> NDArray[np.intp]:
        s = self.slice(block)
        return np.arange(s.start, s.stop)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def rotation(self) -> slice:
        """The hand-eye rotation's three tangent components."""
        s = self.slice("hand_eye")
        return slice(s.start, s.start + 3)

    def translation(self) -> slice:
        """The hand-eye translation's three tangent components."""
        s = self.slice("hand_eye")
        return slice(s.start + 3, s.start + 6)

    def embed(self, blocks: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """A joint (size, size) matrix with the given diagonal blocks, zeros elsewhere."""
        C = np.zeros((self.size, self.size))
        for name, M in blocks.items():
            s = self.slice(name)
            C[s, s] = M
        return C


HAND_EYE = Block("hand_eye", HAND_EYE_NAMES, ("rotation",) * 3 + ("translation",) * 3)
INTRINSICS = Block("intrinsics", INTRINSICS_NAMES, ("pixel",) * 5)
POINT = Block("point", POINT_NAMES, ("position",) * 3)
TARGET = Block("target", TARGET_NAMES, ("rotation",) * 3 + ("translation",) * 3)


def lens_block(coefficients: tuple[str, ...]) -> Block:
    """The lens' coefficients (their names from the camera model, e.g. ``k1 k2 p1 p2``)."""
    return Block("lens", tuple(coefficients), ("coefficient",) * len(coefficients))


def joint_layout(lens_coefficients: tuple[str, ...] = (), board: bool = False) -> Layout:
    """The unknowns: hand-eye, intrinsics, [lens], and the point (fixed-point calibration) or the
    board's pose (a calibration target)."""
    blocks = [HAND_EYE, INTRINSICS]
    if lens_coefficients:
        blocks.append(lens_block(lens_coefficients))
    blocks.append(TARGET if board else POINT)
    return Layout(tuple(blocks))


#: the pinhole fixed-point layout (6 + 5 + 3)
PINHOLE = joint_layout()


def kind_of(name: str) -> str:
    """The kind of a parameter from its name (for names read back from a result file)."""
    if name in HAND_EYE_NAMES:
        return HAND_EYE.kinds[HAND_EYE_NAMES.index(name)]
    if name in INTRINSICS_NAMES:
        return "pixel"
    if name in POINT_NAMES:
        return "position"
    if name in TARGET_NAMES:
        return TARGET.kinds[TARGET_NAMES.index(name)]
    return "coefficient"


#: one "user unit" per kind, in the parameter's own units, and its name: 1 deg, 1 mm, 1 px,
#: 0.001 of a lens coefficient, 1 mm
USER_UNIT = {"rotation": (0.017453292519943295, "deg"), "translation": (1e-3, "mm"), "pixel": (1.0, "px"),
             "coefficient": (1e-3, "x1e-3"), "position": (1e-3, "mm")}


def user_units(names: tuple[str, ...]) -> NDArray[np.float64]:
    """(L,) the user unit of each parameter, in its own units (multiply to get to them)."""
    return np.array([USER_UNIT[kind_of(n)][0] for n in names])


def unit_names(names: tuple[str, ...]) -> list[str]:
    return [USER_UNIT[kind_of(n)][1] for n in names]


def block_indices(names: tuple[str, ...], block: str) -> list[int]:
    """Indices of a block's parameters in an order of names (``hand_eye_rotation``,
    ``hand_eye_translation``, ``intrinsics``, ``lens``, ``point``)."""
    kinds = {"hand_eye_rotation": HAND_EYE_NAMES[:3], "hand_eye_translation": HAND_EYE_NAMES[3:],
             "intrinsics": INTRINSICS_NAMES, "point": POINT_NAMES}
    if block == "lens":
        return [k for k, n in enumerate(names) if kind_of(n) == "coefficient"]
    return [names.index(n) for n in kinds[block] if n in names]
