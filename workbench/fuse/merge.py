"""Multi-view merging (the coral paper, section 4): per class, per-view 3D boxes whose 3D IoU
exceeds a threshold (default 0.6; the paper also used 0.8) are joined into one object by
union-find (connected components of the "overlaps" graph). The merged box is the extent of
the members' faces (or of their boxes when they carry no faces); the score is the members'
mean, and the member detection ids are kept for inspection.

Candidate pairs come from a k-d tree on box centres (only boxes whose centres are closer
than their half diagonals can overlap), so 10,000 boxes do not need 10^8 IoUs.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from workbench.labels.fitting import FitConfig, fit_upright


def _aabb_iou_pairs(lo: np.ndarray, hi: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    inter = np.prod(np.clip(np.minimum(hi[i], hi[j]) - np.maximum(lo[i], lo[j]), 0, None), axis=1)
    vol = np.prod(hi - lo, axis=1)
    union = vol[i] + vol[j] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def merge_views(
    view_boxes: pd.DataFrame,
    iou_threshold: float = 0.6,
    vertices: np.ndarray | None = None,
    faces: np.ndarray | None = None,
    from_faces: bool = True,
    box_fit: str = "min_area",
) -> pd.DataFrame:
    """Merged objects: box columns, class, score, n_views and member det_ids.

    ``vertices`` / ``faces`` (the mesh) let merged boxes come from the members' faces, fitted
    as ``box_fit``: "aabb" (the paper's min / max of x, y, z) or "min_area" (an upright box
    by rotating calipers, aligned with the object like the truth boxes; up = +z)."""

    boxes = view_boxes[view_boxes["cx"].notna()].reset_index(drop=True)
    rows = []
    for name, part in boxes.groupby("class", sort=True):
        centre = part[["cx", "cy", "cz"]].to_numpy(float)
        size = part[["sx", "sy", "sz"]].to_numpy(float)
        lo, hi = centre - size / 2, centre + size / 2
        n = len(part)
        if n > 1:
            reach = np.linalg.norm(size, axis=1) / 2
            pairs = cKDTree(centre).query_pairs(
                r=2 * float(reach.max()) + 1e-9, output_type="ndarray"
            )
            if len(pairs):
                i, j = pairs[:, 0], pairs[:, 1]
                close = np.linalg.norm(centre[i] - centre[j], axis=1) <= reach[i] + reach[j]
                i, j = i[close], j[close]
                linked = _aabb_iou_pairs(lo, hi, i, j) > iou_threshold
                i, j = i[linked], j[linked]
            else:
                i = j = np.zeros(0, np.int64)
        else:
            i = j = np.zeros(0, np.int64)
        graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
        _, labels = connected_components(graph, directed=False)
        # Members of each merged object, without a scan of all boxes per object.
        order = np.argsort(labels, kind="stable")
        cuts = np.flatnonzero(np.diff(labels[order])) + 1
        groups = np.split(order, cuts)
        scores = part["score"].to_numpy(float)
        frame_ids = part["frame_id"].to_numpy()
        det_ids = part["det_id"].to_numpy().astype(int)
        face_lists = part["faces"].tolist() if "faces" in part.columns else [None] * n
        for members in groups:
            member_faces = [
                face_lists[m] for m in members if face_lists[m] is not None and len(face_lists[m])
            ]
            yaw = 0.0
            if from_faces and vertices is not None and faces is not None and member_faces:
                used = np.unique(np.concatenate(member_faces))
                pts = vertices[faces[used]].reshape(-1, 3)
                if box_fit == "min_area" and len(pts) >= 3:
                    fit = fit_upright(pts, FitConfig(method="min_area"))
                    c, s, yaw = fit.box.center, fit.box.size, fit.yaw
                else:
                    m_lo, m_hi = pts.min(axis=0), pts.max(axis=0)
                    c, s = (m_lo + m_hi) / 2, m_hi - m_lo
            else:
                m_lo, m_hi = lo[members].min(axis=0), hi[members].max(axis=0)
                c, s = (m_lo + m_hi) / 2, m_hi - m_lo
            rows.append({"class": name, "cx": c[0], "cy": c[1], "cz": c[2], "sx": s[0], "sy": s[1], "sz": s[2], "yaw": float(yaw),
                         "score": float(scores[members].mean()), "max_score": float(scores[members].max()),
                         "n_views": int(len(set(frame_ids[members].tolist()))), "n_members": int(len(members)),
                         "member_det_ids": det_ids[members].tolist()})  # fmt: skip
    out = pd.DataFrame(
        rows,
        columns=[
            "class",
            "cx",
            "cy",
            "cz",
            "sx",
            "sy",
            "sz",
            "yaw",
            "score",
            "max_score",
            "n_views",
            "n_members",
            "member_det_ids",
        ],
    )
    out.insert(0, "object_id", np.arange(len(out)))
    out["R"] = [
        np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        .reshape(9)
        .tolist()
        for y in out["yaw"]
    ]
    return out
