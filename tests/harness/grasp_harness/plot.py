"""Pictures of replayed frames: the object's box as a wireframe with the generated and the true hand
skeletons, in 3-D (matplotlib, no display needed)."""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from .report import FrameResult, per_sample_mpjpe_mm  # noqa: E402

# HO-3D joint order: 0 wrist; index 1-2-3 tip 17; middle 4-5-6 tip 18; little 7-8-9 tip 20;
# ring 10-11-12 tip 19; thumb 13-14-15 tip 16.
FINGER_CHAINS = {
    "index": (0, 1, 2, 3, 17),
    "middle": (0, 4, 5, 6, 18),
    "little": (0, 7, 8, 9, 20),
    "ring": (0, 10, 11, 12, 19),
    "thumb": (0, 13, 14, 15, 16),
}


def box_edges(corners: np.ndarray) -> list[tuple[int, int]]:
    """The 12 edges of a box from its 8 corners, whatever their order.

    Nearest neighbours are not enough (a flat box's face diagonal can be shorter than its long
    edge). Instead: the three edges at corner 0 are the three corner differences whose subset sums
    land on the other corners; each corner then gets a 3-bit label, and edges join labels that
    differ in one bit.
    """
    corners = np.asarray(corners, dtype=np.float64)
    diffs = corners - corners[0]
    best = None
    for a, b, c in itertools.combinations(range(1, 8), 3):
        labels, residual = {}, 0.0
        for bits in itertools.product((0, 1), repeat=3):
            target = bits[0] * diffs[a] + bits[1] * diffs[b] + bits[2] * diffs[c]
            distances = np.linalg.norm(diffs - target, axis=1)
            nearest = int(np.argmin(distances))
            residual += float(distances[nearest])
            labels[nearest] = bits
        if len(labels) == 8 and (best is None or residual < best[0]):
            best = (residual, labels)
    if best is None:
        raise ValueError("the 8 corners do not form a box")
    labels = best[1]
    return sorted((i, j) for i, j in itertools.combinations(range(8), 2)
                  if sum(x != y for x, y in zip(labels[i], labels[j])) == 1)


def _draw_skeleton(ax, joints: np.ndarray, color: str, label: str, alpha: float = 1.0) -> None:
    for n, chain in enumerate(FINGER_CHAINS.values()):
        pts = joints[list(chain)]
        ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color=color, alpha=alpha, linewidth=1.8,
                label=label if n == 0 else None)
    ax.scatter(joints[:, 0], joints[:, 1], joints[:, 2], color=color, alpha=alpha, s=8)


def _set_equal_axes(ax, points: np.ndarray) -> None:
    centre = (points.max(axis=0) + points.min(axis=0)) / 2
    half = (points.max(axis=0) - points.min(axis=0)).max() / 2 + 0.01
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)


def draw_frame(result: FrameResult, path: Path) -> Path:
    """One PNG: box wireframe, true joints (black), sample 0 (red), the other samples faint."""
    frame, grasps = result.frame, result.grasps
    fig = plt.figure(figsize=(6.4, 6.0), dpi=100)
    ax = fig.add_subplot(projection="3d")
    corners = frame.obj_corners
    for i, j in box_edges(corners):
        ax.plot(*zip(corners[i], corners[j]), color="tab:blue", linewidth=1.0)
    _draw_skeleton(ax, frame.hand_joints, "black", "true joints (annotation)")
    errors = per_sample_mpjpe_mm(grasps.joints, frame.hand_joints)
    order = np.argsort(grasps.sample_indices)
    for rank, s in enumerate(order):
        if rank == 0:
            _draw_skeleton(ax, grasps.joints[s], "tab:red", f"sample 0 ({errors[s]:.0f} mm)")
        else:
            _draw_skeleton(ax, grasps.joints[s], "tab:orange",
                           "other samples" if rank == 1 else None, alpha=0.25)
    everything = np.concatenate([corners, frame.hand_joints, grasps.joints.reshape(-1, 3)])
    _set_equal_axes(ax, everything)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{frame.key} {frame.obj_name}\nbest of {len(order)}: {errors.min():.0f} mm")
    ax.view_init(elev=20, azim=-60)
    ax.legend(loc="upper left", fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def draw_some(results: list[FrameResult], out_dir: Path, per_sequence: int = 2,
              limit: int = 8) -> list[Path]:
    """Pictures of the first answered frames of each sequence (spread over the sequence)."""
    by_sequence: dict[str, list[FrameResult]] = {}
    for r in results:
        if r.answered:
            by_sequence.setdefault(r.frame.sequence, []).append(r)
    written = []
    for seq, rs in sorted(by_sequence.items()):
        picks = np.linspace(0, len(rs) - 1, num=min(per_sequence, len(rs))).round().astype(int)
        for i in sorted(set(picks.tolist())):
            if len(written) >= limit:
                return written
            r = rs[i]
            written.append(draw_frame(r, Path(out_dir) / f"{seq}_{r.frame.frame}.png"))
    return written


def gripper_outline(position: np.ndarray, rotation: np.ndarray, width: float, tcp_offset: float,
                    finger_length: float = 0.045) -> list[np.ndarray]:
    """A parallel-jaw gripper as line strips in the answer's frame: two fingers along the pose's z
    ending at the tool centre point, a palm bar along y between them, and a stem back to the parent
    link (the pose's origin). `rotation` has the pose's axes as columns (x, y, z)."""
    y, z = rotation[:, 1], rotation[:, 2]
    centre = position + tcp_offset * z
    half = 0.5 * width * y
    base = centre - finger_length * z
    return [np.array([base + half, centre + half]), np.array([base - half, centre - half]),
            np.array([base - half, base + half]), np.array([position, base])]


def draw_gripper_grasps(corners: np.ndarray, hands: np.ndarray, grippers: list[dict], tcp_offset: float,
                        title: str, path: Path) -> Path:
    """One PNG, two views side by side: the box with the hands (left) and with the gripper grasps
    derived from them (right), the best-scored of each in a strong colour, the rest faint; an
    infeasible gripper grasp (wider than the gripper) dashed."""
    fig = plt.figure(figsize=(11.0, 5.4), dpi=100)
    everything = np.concatenate([corners, hands.reshape(-1, 3)] +
                                [np.concatenate(gripper_outline(g["position"], g["rotation"], g["width"], tcp_offset))
                                 for g in grippers])
    for n, what in enumerate(("hands", "gripper grasps")):
        ax = fig.add_subplot(1, 2, n + 1, projection="3d")
        for i, j in box_edges(corners):
            ax.plot(*zip(corners[i], corners[j]), color="tab:blue", linewidth=1.0)
        for rank in range(len(hands)):
            strong = rank == 0
            if what == "hands":
                _draw_skeleton(ax, hands[rank], "tab:red" if strong else "tab:orange",
                               "best score" if strong else ("others" if rank == 1 else None),
                               alpha=1.0 if strong else 0.3)
                continue
            g = grippers[rank]
            for k, strip in enumerate(gripper_outline(g["position"], g["rotation"], g["width"], tcp_offset)):
                ax.plot(strip[:, 0], strip[:, 1], strip[:, 2], color="tab:green" if strong else "tab:olive",
                        alpha=1.0 if strong else 0.35, linewidth=2.2 if strong else 1.2,
                        linestyle="-" if g["feasible"] else "--",
                        label=("best score" if strong else ("others" if rank == 1 else None)) if k == 0 else None)
        _set_equal_axes(ax, everything)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(what)
        ax.view_init(elev=20, azim=-60)
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
