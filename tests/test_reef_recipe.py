"""The welded, crowded reef and its segmenter-like labels (``data_recipes.reef_survey``,
``data_recipes.reef_labels``): the issue's difficulty targets on the default reef, each kind
of label error at its rate, and the measures against brute force.

Cost: about 12 s on one test worker."""

from dataclasses import replace

import numpy as np
import pytest

from data_recipes import config_for, reef_survey
from data_recipes.reef_labels import (
    NO_ERRORS,
    SegmentationErrors,
    mesh_pieces,
    reef_difficulty,
    segmenter_labels,
)


def difficulty_of(config):
    mesh, truth, predicted = reef_survey.build_scene(config)
    measured = reef_difficulty(
        mesh["vertices"], mesh["faces"], mesh["face_instance"], mesh["face_class"], predicted
    )
    return mesh, truth, predicted, measured


@pytest.mark.parametrize("seed", [0, 2, 7])
def test_default_reef_is_one_welded_crowded_surface(seed):
    mesh, truth, _, measured = difficulty_of(config_for("reef_survey", "default", seed))
    assert measured["mesh_pieces"] <= 3
    assert measured["colonies_near_another"] >= 0.3
    assert measured["colonies_near_same_class"] > 0
    assert measured["n_colonies"] == len(truth) == 40
    # Every colony shares vertices with the seabed: its faces and the seabed's meet.
    seabed_vertices = set(mesh["faces"][mesh["face_instance"] < 0].ravel().tolist())
    for colony in range(len(truth)):
        used = set(mesh["faces"][mesh["face_instance"] == colony].ravel().tolist())
        assert used & seabed_vertices, f"colony {colony} does not touch the seabed"


def test_clean_preset_has_separated_colonies_and_true_labels():
    mesh, _, predicted, measured = difficulty_of(config_for("reef_survey", "clean", 73))
    assert measured["mesh_pieces"] == 1
    assert measured["colonies_near_another"] == 0
    np.testing.assert_array_equal(predicted, mesh["face_class"])


def test_truth_boxes_hold_each_colony_and_bridges_add_no_vertices():
    config = config_for("reef_survey", "tiny", 1)
    welded, truth, _ = reef_survey.build_scene(config)
    loose, _, _ = reef_survey.build_scene(replace(config, weld=False))
    np.testing.assert_array_equal(welded["vertices"], loose["vertices"])
    assert len(welded["faces"]) > len(loose["faces"])
    np.testing.assert_array_equal(welded["faces"][: len(loose["faces"])], loose["faces"])
    assert mesh_pieces(len(loose["vertices"]), loose["faces"]) == len(truth) + 1


@pytest.fixture(scope="module")
def clean_tiny():
    mesh, _, _ = reef_survey.build_scene(config_for("reef_survey", "tiny", 3))
    return mesh


def labels_with(mesh, **rates):
    errors = replace(NO_ERRORS, **rates)
    return segmenter_labels(
        mesh["vertices"], mesh["faces"], mesh["face_instance"], mesh["face_class"],
        len(reef_survey.CLASSES), errors, np.random.default_rng(0),
    )  # fmt: skip


def measure(mesh, predicted):
    return reef_difficulty(
        mesh["vertices"], mesh["faces"], mesh["face_instance"], mesh["face_class"], predicted
    )


def test_no_errors_gives_the_true_labels(clean_tiny):
    np.testing.assert_array_equal(labels_with(clean_tiny), clean_tiny["face_class"])


def test_whole_colony_errors_relabel_every_face_of_a_colony(clean_tiny):
    predicted = labels_with(clean_tiny, colony_class_rate=1.0)
    measured = measure(clean_tiny, predicted)
    assert measured["colonies_wrong_class"] == 1.0 and measured["coral_faces_wrong"] == 1.0
    instance = clean_tiny["face_instance"]
    for colony in np.unique(instance[instance >= 0]):
        assert len(np.unique(predicted[instance == colony])) == 1  # one class per colony
    assert (predicted[instance < 0] == -1).all()


def test_bleeding_labels_only_seabed_next_to_a_colony(clean_tiny):
    from scipy.spatial import cKDTree

    width = 0.06
    predicted = labels_with(clean_tiny, bleed_width=width)
    instance, true = clean_tiny["face_instance"], clean_tiny["face_class"]
    bled = (instance < 0) & (predicted >= 0)
    assert bled.any() and (predicted[instance >= 0] == true[instance >= 0]).all()
    coral_vertices = clean_tiny["vertices"][np.unique(clean_tiny["faces"][instance >= 0])]
    centres = clean_tiny["vertices"][clean_tiny["faces"][bled]].mean(axis=1)
    distance, _ = cKDTree(coral_vertices).query(centres)
    assert distance.max() < 1.5 * width  # at most the widest colony's bleed


def test_missed_patches_reach_their_rate_in_patches(clean_tiny):
    predicted = labels_with(clean_tiny, missed_patch_rate=0.1, patch_radius=0.08)
    measured = measure(clean_tiny, predicted)
    assert 0.1 <= measured["coral_faces_missed"] < 0.2
    assert measured["coral_faces_missed"] == measured["coral_faces_wrong"]
    assert measured["seabed_faces_as_coral"] == 0


@pytest.mark.parametrize(
    "rates", [{"colony_class_rate": 1.5}, {"bleed_width": -0.1}, {"face_noise_rate": -0.01}]
)
def test_rates_out_of_range_are_refused_by_name(rates):
    with pytest.raises(ValueError, match=list(rates)[0]):
        SegmentationErrors(**rates)


def test_mesh_pieces_and_neighbours_against_brute_force():
    # Two triangles sharing one vertex (one piece), one apart; an unused vertex.
    vertices = np.array(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0], [5, 5, 0], [6, 5, 0], [5, 6, 0],
         [9, 9, 9]], float,
    )  # fmt: skip
    faces = np.array([[0, 1, 2], [1, 3, 4], [5, 6, 7]])
    assert mesh_pieces(len(vertices), faces) == 2
    instance = np.array([0, 1, 2])
    true = np.array([0, 0, 1])
    measured = reef_difficulty(vertices, faces, instance, true, true, near=0.15)
    assert measured["colonies_near_another"] == pytest.approx(2 / 3)  # 0 and 1 share vertex 1
    assert measured["colonies_near_same_class"] == pytest.approx(2 / 3)
    far = reef_difficulty(vertices, faces, instance, true, np.array([1, -1, 1]))
    assert far["colonies_wrong_class"] == pytest.approx(2 / 3)
    assert far["coral_faces_missed"] == pytest.approx(1 / 3)


def test_scene_folder_difficulty_equals_the_recipes(tmp_path):
    import data_recipes
    from data_recipes.reef_labels import scene_difficulty
    from workbench.dataio.scene_folder import read_scene

    config = config_for("reef_survey", "tiny", 5)
    scene = read_scene(reef_survey.main(replace(config, progress=False), tmp_path / "reef"))
    _, _, _, measured = difficulty_of(config)
    assert scene_difficulty(scene) == measured
    indoor = data_recipes.run("indoor_rooms", tmp_path / "room", preset="tiny", progress=False)
    assert scene_difficulty(read_scene(indoor)) is None  # no segmenter labels
