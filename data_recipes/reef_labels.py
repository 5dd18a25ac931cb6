"""The reef's per-face labels as a multi-view segmenter gives them, and how hard a reef is.

A segmenter such as the coral paper's nViewNet labels each face of a photogrammetric reef
model from the images that see it. Its errors are coherent, not independent per face:

- **boundary bleeding**: the seabed around a colony's foot takes the colony's class;
- **whole-colony class errors**: every face of a colony gets one wrong class;
- **missed patches**: compact patches of a colony are labelled seabed (-1);
- a little per-face noise on top.

``segmenter_labels`` applies them at configurable rates (``SegmentationErrors``);
``reef_difficulty`` measures what a reef makes hard: how many mesh pieces it has, how many
colonies lie within 0.15 m of another (of the same class), and the error rates actually
reached. Both are plain numpy / scipy over the recipe's arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SEABED = -1


@dataclass(frozen=True)
class SegmentationErrors:
    """Rates of a segmenter's errors on the reef's faces (0 everywhere: the true labels).

    colony_class_rate: share of colonies whose every face gets one other class.
    bleed_width: metres; seabed faces whose centre lies within this distance of a colony
        (scaled per colony by U(0.5, 1.5)) take that colony's predicted class.
    missed_patch_rate: share of coral faces labelled seabed, in patches of
        ``patch_radius`` metres around random faces of a colony.
    face_noise_rate: share of coral faces that get a random label (seabed included).
    """

    colony_class_rate: float = 0.1
    bleed_width: float = 0.06
    missed_patch_rate: float = 0.08
    patch_radius: float = 0.08
    face_noise_rate: float = 0.02

    def __post_init__(self) -> None:
        for name in ("colony_class_rate", "missed_patch_rate", "face_noise_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"SegmentationErrors.{name} must lie in [0, 1], got {value!r}")
        for name in ("bleed_width", "patch_radius"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"SegmentationErrors.{name} must be >= 0 metres, got {value!r}")


NO_ERRORS = SegmentationErrors(0.0, 0.0, 0.0, 0.0, 0.0)


def face_centres(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) centroids of the (F, 3) faces over (V, 3) vertices."""
    return vertices[faces].mean(axis=1)


def segmenter_labels(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_instance: np.ndarray,
    face_class: np.ndarray,
    n_classes: int,
    errors: SegmentationErrors,
    rng: np.random.Generator,
) -> np.ndarray:
    """Per-face class labels with a segmenter's errors.

    Args:
        vertices: (V, 3) metres; faces: (F, 3) vertex indices.
        face_instance: (F,) colony id of each face, -1 on the seabed.
        face_class: (F,) true class id of each face, -1 on the seabed.
        n_classes: number of coral classes (ids 0..n_classes-1).
    Returns:
        (F,) int32 predicted class ids, -1 for seabed.
    """
    from scipy.spatial import cKDTree

    predicted = face_class.astype(np.int32).copy()
    colonies = np.unique(face_instance[face_instance >= 0])
    centres = face_centres(vertices, faces)
    # Whole colonies of the wrong class: the segmenter takes one colony for another species.
    colony_class = {}
    for colony in colonies.tolist():
        members = face_instance == colony
        true_class = int(np.bincount(face_class[members]).argmax())
        label = true_class
        if n_classes > 1 and rng.random() < errors.colony_class_rate:
            label = int(rng.choice([c for c in range(n_classes) if c != true_class]))
        colony_class[colony] = label
        predicted[members] = label
    # Boundary bleeding: the seabed around each colony takes its (predicted) class.
    seabed = np.flatnonzero(face_instance < 0)
    if errors.bleed_width > 0 and len(colonies) and len(seabed):
        coral_vertices = np.unique(faces[face_instance >= 0].ravel())
        vertex_colony = np.full(len(vertices), -1, np.int64)
        for k in range(3):  # a colony's vertices are those its faces use
            vertex_colony[faces[face_instance >= 0, k]] = face_instance[face_instance >= 0]
        width = {c: errors.bleed_width * rng.uniform(0.5, 1.5) for c in colonies.tolist()}
        tree = cKDTree(vertices[coral_vertices])
        distance, nearest = tree.query(
            centres[seabed], distance_upper_bound=1.5 * errors.bleed_width
        )
        near = np.isfinite(distance)
        owner = np.full(len(seabed), -1, np.int64)
        owner[near] = vertex_colony[coral_vertices[nearest[near]]]
        bled = near & (distance < np.array([width.get(int(o), 0.0) for o in owner]))
        predicted[seabed[bled]] = [colony_class[int(o)] for o in owner[bled]]
    # Missed patches: compact parts of colonies labelled seabed.
    coral = np.flatnonzero(face_instance >= 0)
    target = int(round(errors.missed_patch_rate * len(coral)))
    if target:  # a patch radius of 0 misses single faces
        missed = np.zeros(len(faces), bool)
        trees = {c: (idx, cKDTree(centres[idx])) for c in colonies.tolist()
                 for idx in [np.flatnonzero(face_instance == c)]}  # fmt: skip
        for _ in range(100 * len(coral)):
            if missed[coral].sum() >= target:
                break
            seed = int(coral[rng.integers(len(coral))])
            idx, tree = trees[int(face_instance[seed])]
            radius = errors.patch_radius * rng.uniform(0.5, 1.5)
            missed[idx[tree.query_ball_point(centres[seed], radius)]] = True
        predicted[missed] = SEABED
    # Per-face noise.
    noisy = coral[rng.random(len(coral)) < errors.face_noise_rate]
    predicted[noisy] = rng.integers(-1, n_classes, len(noisy))
    return predicted


def mesh_pieces(n_vertices: int, faces: np.ndarray) -> int:
    """Connected pieces of a triangle mesh over shared vertices (faces only: vertices no face
    uses are not counted)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(faces) == 0:
        return 0
    rows = np.repeat(faces[:, 0], 2)
    cols = faces[:, 1:].ravel()
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, n_vertices))
    _, labels = connected_components(graph, directed=False)
    return int(len(np.unique(labels[np.unique(faces.ravel())])))


def reef_difficulty(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_instance: np.ndarray,
    face_class_true: np.ndarray,
    face_class_predicted: np.ndarray,
    near: float = 0.15,
) -> dict:
    """What makes a reef hard for the back-projection refinements, measured.

    Args:
        vertices (V, 3), faces (F, 3); face_instance (F,) colony id or -1; face_class_true,
        face_class_predicted (F,) class ids or -1 (seabed).
        near: metres; two colonies are neighbours when a vertex of one lies this close to a
            vertex of the other.
    Returns:
        a dict: n_faces, mesh_pieces, n_colonies, colonies_near_another and
        colonies_near_same_class (shares of colonies), and the segmentation's error rates:
        coral_faces_wrong (share of coral faces whose label is not their class),
        coral_faces_missed (labelled seabed), seabed_faces_as_coral (share of seabed faces),
        colonies_wrong_class (share of colonies whose majority label is another class).
    """
    from scipy.spatial import cKDTree

    colonies = np.unique(face_instance[face_instance >= 0])
    colony_vertices, colony_class = {}, {}
    for colony in colonies.tolist():
        members = face_instance == colony
        colony_vertices[colony] = vertices[np.unique(faces[members].ravel())]
        colony_class[colony] = int(np.bincount(face_class_true[members]).argmax())
    everything = np.vstack(list(colony_vertices.values())) if len(colonies) else np.zeros((0, 3))
    owner = np.concatenate([np.full(len(v), c) for c, v in colony_vertices.items()]) if len(colonies) else np.zeros(0)  # fmt: skip
    tree = cKDTree(everything) if len(everything) else None
    near_any = near_same = 0
    for colony, own in colony_vertices.items():
        hits = tree.query_ball_point(own, near)
        others = {int(owner[j]) for row in hits for j in row} - {colony}
        near_any += bool(others)
        near_same += any(colony_class[o] == colony_class[colony] for o in others)
    coral = face_instance >= 0
    wrong_colonies = 0
    for colony in colonies.tolist():
        labels = face_class_predicted[face_instance == colony]
        labels = labels[labels >= 0]
        majority = int(np.bincount(labels).argmax()) if len(labels) else -1
        wrong_colonies += majority != colony_class[colony]
    n_colonies = max(len(colonies), 1)
    return {
        "n_faces": int(len(faces)),
        "mesh_pieces": mesh_pieces(len(vertices), faces),
        "n_colonies": int(len(colonies)),
        "colonies_near_another": near_any / n_colonies,
        "colonies_near_same_class": near_same / n_colonies,
        "coral_faces_wrong": float(np.mean(face_class_predicted[coral] != face_class_true[coral]))
        if coral.any() else 0.0,
        "coral_faces_missed": float(np.mean(face_class_predicted[coral] < 0)) if coral.any() else 0.0,
        "seabed_faces_as_coral": float(np.mean(face_class_predicted[~coral] >= 0))
        if (~coral).any() else 0.0,
        "colonies_wrong_class": wrong_colonies / n_colonies,
    }  # fmt: skip


def scene_difficulty(scene) -> dict | None:
    """``reef_difficulty`` of a scene read from its folder (a reef_survey scene: per-vertex
    instances, and the true and segmenter face labels in mesh_labels.npz); None when the
    folder lacks them."""
    from workbench.dataio.scene_folder import read_face_labels

    mesh = scene.mesh
    true = read_face_labels(scene, "face_class_id_true")
    predicted = read_face_labels(scene)
    if mesh is None or mesh.instance_id is None or true is None or predicted is None:
        return None
    face_instance = mesh.instance_id[mesh.faces[:, 0]]
    return reef_difficulty(mesh.vertices, mesh.faces, face_instance, true, predicted)
