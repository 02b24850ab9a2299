"""update-map's rules on a hand-built room: add, move, retire, permanence, confidence gating, a mislocalized run."""

from __future__ import annotations

import numpy as np
import pytest

from tests.semantic.update_world import BEFORE, CAMERA, config, loop_poses, room_map, run_of, semantic_map_of
from vlmgloc.errors import SemanticMapError
from vlmgloc.semantic.build import semantic_map_from_landmarks
from vlmgloc.semantic.encoder import load_encoder
from vlmgloc.semantic.update import (
    ChangeReport,
    RunPoses,
    UpdateRules,
    decide_changes,
    run_evidence,
    run_misses,
    sighting_rates,
    update_map,
    update_semantic_map,
)
from vlmgloc.semantic.visibility import visible_landmarks


@pytest.fixture(scope="module")
def parent():
    return semantic_map_of(BEFORE)


def _update(parent, runs, rules=None, base_rates=None):
    cfg = config()
    return update_map(parent, runs, room_map(), cfg, load_encoder(cfg.encoder), "lab", rules, base_rates=base_rates)


def _without(*names):
    return {k: v for k, v in BEFORE.items() if k not in names}


def _labels(semantic_map):
    return sorted(lm.label for lm in semantic_map.landmarks)


def test_an_unchanged_world_changes_nothing(parent, rng):
    updated, report = _update(parent, [run_of("u0", BEFORE, rng), run_of("u1", BEFORE, rng)])
    assert not report.changed
    assert all(r["accepted"] and r["agreement"] > 0.9 for r in report.runs)
    assert _labels(updated) == _labels(parent)
    assert np.array_equal(updated.string_index, parent.string_index) and updated.strings == parent.strings


# how often the room's VLM names each object it has in view: the bin and the box are rarely listed
LISTING = {"chair": 0.6, "box": 0.08, "plant": 0.5, "bin": 0.05, "door": 0.7, "sign": 0.4}
POSE_NOISE = (0.15, 0.02)


def _listing_rates(parent):
    """The mapping run's sighting rates of the noisy room: each object's listing probability."""
    rates = {label: LISTING.get(name, 1.0) for name, (_, _, _, label) in BEFORE.items()}
    return np.array([rates[lm.label] for lm in parent.landmarks])


def test_an_unchanged_world_seen_by_a_forgetful_vlm_changes_nothing(parent):
    """Correctly localized runs (pose noise of a converged filter) whose VLM names what it sees at the
    mapping run's rates, some hardly ever, and calls a passing reflection a mirror once a run: no add,
    no retirement, however many runs."""
    ghost = dict(BEFORE, mirror=(6.0, 1.0, "QS", "round wall mirror"))
    for seed in range(4):
        rng = np.random.default_rng(seed)
        runs = [
            run_of(f"u{i}", ghost, rng, listing={**LISTING, "mirror": 1.0 / 96}, pose_noise=POSE_NOISE)
            for i in range(3)
        ]
        _, report = _update(parent, runs, base_rates=_listing_rates(parent))
        assert all(r["accepted"] for r in report.runs)
        assert report.added == [] and report.moved == [] and report.retired == [], seed


def test_a_rarely_named_object_is_missed_only_when_the_run_should_have_named_it(parent, rng):
    """The bin is named in 5 % of the frames it is in view: a run that names it never is no evidence it
    left; the chair (60 %) not named once in its frames is."""
    world = _without("bin", "chair")
    run = run_of("u0", world, rng, listing=LISTING, pose_noise=POSE_NOISE)
    cfg = config()
    evidence = run_evidence(run, parent.landmarks, room_map(), 80.5, cfg, UpdateRules(), "lab")
    static = np.array([lm.perm == "S" for lm in parent.landmarks])
    missed, seen = run_misses(evidence, _listing_rates(parent), static, UpdateRules())
    labels = [lm.label for lm in parent.landmarks]
    assert missed[labels.index("black mesh office chair")] and not seen[labels.index("black mesh office chair")]
    assert not missed[labels.index("blue recycling bin")]
    assert not missed.any() or set(np.array(labels)[missed]) == {"black mesh office chair"}


def test_a_removed_object_named_at_its_usual_rate_is_still_retired(parent, rng):
    world = _without("chair")
    runs = [run_of(f"u{i}", world, rng, listing=LISTING, pose_noise=POSE_NOISE) for i in range(2)]
    _, report = _update(parent, runs, base_rates=_listing_rates(parent))
    assert [r["label"] for r in report.retired] == ["black mesh office chair"]
    assert report.added == [] and report.moved == []


def test_sighting_rates_are_sightings_over_frames_in_view(parent):
    """A landmark's rate is its mapping sightings over the mapping poses with it in the camera cone and
    in range (counted here pose by pose; the room has no inner wall); too few such poses: no rate."""
    poses = loop_poses()
    rules = UpdateRules()
    landmarks = [type(lm)(**{**lm.to_dict(), "n_observations": 3}) for lm in parent.landmarks]
    rates = sighting_rates(landmarks, poses, room_map(), 80.5, rules)
    for landmark, rate in zip(landmarks, rates):
        bearing = np.arctan2(landmark.y - poses[:, 1], landmark.x - poses[:, 0]) - poses[:, 2]
        inside = np.abs((bearing + np.pi) % (2 * np.pi) - np.pi) <= np.radians(80.5 / 2)
        near = np.hypot(landmark.x - poses[:, 0], landmark.y - poses[:, 1]) <= rules.view_range_m
        in_view = int((inside & near).sum())
        assert in_view >= rules.min_in_view and rate == pytest.approx(3 / in_view), landmark.label
    assert np.isnan(sighting_rates(landmarks, poses[:2], room_map(), 80.5, rules)).all()


def test_an_object_seen_once_in_each_run_is_not_added(parent, rng):
    """Two runs with one sighting each are no more evidence than one mapping sighting (the build keeps
    landmarks seen in min_observations frames): not an object."""
    world = dict(BEFORE, cone=(6.0, 2.0, "QS", "orange traffic cone"))
    runs = [run_of(f"u{i}", world, rng, listing={"cone": 1.5 / 96}) for i in range(2)]
    _, report = _update(parent, runs)
    assert report.added == []


def test_a_removed_object_is_retired_once_two_runs_miss_it(parent, rng):
    world = _without("box")
    _, one = _update(parent, [run_of("u0", world, rng)])
    assert one.retired == []  # one run is not enough
    updated, two = _update(parent, [run_of("u0", world, rng), run_of("u1", world, rng)])
    assert [r["label"] for r in two.retired] == ["brown cardboard box"]
    assert "brown cardboard box" not in _labels(updated) and len(updated.landmarks) == len(BEFORE) - 1


def test_a_new_object_is_added_only_when_two_runs_see_it(parent, rng):
    world = dict(BEFORE, cone=(6.0, 2.0, "QS", "orange traffic cone"))
    _, once = _update(parent, [run_of("u0", world, rng), run_of("u1", BEFORE, rng)])
    assert once.added == []
    updated, twice = _update(parent, [run_of("u0", world, rng), run_of("u1", world, rng)])
    assert [a["label"] for a in twice.added] == ["orange traffic cone"]
    cone = next(lm for lm in updated.landmarks if lm.label == "orange traffic cone")
    assert np.hypot(cone.x - 6.0, cone.y - 2.0) < 0.3
    assert cone.perm == "QS"


def test_a_moved_object_moves_its_landmark(parent, rng):
    world = dict(BEFORE, plant=(9.5, 5.0, "QS", "green potted plant"))
    updated, report = _update(parent, [run_of("u0", world, rng), run_of("u1", world, rng)])
    assert [m["label"] for m in report.moved] == ["green potted plant"]
    assert report.moved[0]["from"] == [4.0, 7.0]
    assert report.added == [] and report.retired == []
    plant = next(lm for lm in updated.landmarks if lm.label == "green potted plant")
    assert np.hypot(plant.x - 9.5, plant.y - 5.0) < 0.3
    assert len(updated.landmarks) == len(parent.landmarks)


def test_a_static_landmark_is_not_retired_by_a_few_misses(parent, rng):
    world = _without("printer")
    _, two = _update(parent, [run_of(f"u{i}", world, rng) for i in range(2)])
    assert two.retired == []
    _, three = _update(parent, [run_of(f"u{i}", world, rng) for i in range(3)])
    assert [r["label"] for r in three.retired] == ["white laser printer on a stand"]


def test_dynamic_objects_are_never_mapped(parent, rng):
    world = dict(BEFORE, person=(6.0, 2.0, "D", "person in a red jacket"))
    _, report = _update(parent, [run_of(f"u{i}", world, rng) for i in range(3)])
    assert report.added == []


def test_frames_the_localizer_was_not_sure_of_are_ignored(parent, rng):
    world = _without("box")
    unsure = run_of("u1", world, rng, confident=False)
    _, report = _update(parent, [run_of("u0", world, rng), unsure])
    assert report.retired == []
    assert report.runs[1]["confident_frames"] == 0 and not report.runs[1]["accepted"]
    wide = run_of("u1", world, rng, sigma_m=3.0)  # "converged", but its covariance says otherwise
    _, report = _update(parent, [run_of("u0", world, rng), wide])
    assert report.retired == [] and report.runs[1]["confident_frames"] == 0


def test_a_mislocalized_run_is_rejected_and_does_not_touch_the_map(parent, rng):
    world = _without("box")
    shifted = run_of("kidnapped", world, rng, shift=(3.0, 1.5))
    updated, report = _update(parent, [run_of("u0", world, rng), shifted, run_of("u2", world, rng)])
    by_name = {r["sequence"]: r for r in report.runs}
    assert not by_name["kidnapped"]["accepted"] and "localized wrongly" in by_name["kidnapped"]["reason"]
    assert by_name["u0"]["accepted"] and by_name["u2"]["accepted"]
    assert [r["label"] for r in report.retired] == ["brown cardboard box"]
    assert report.added == [] and report.moved == []
    assert updated.lineage[-1]["rejected_sequences"] == ["kidnapped"]
    # two wrongly localized runs agreeing with each other still change nothing
    _, report = _update(
        parent, [run_of("a", BEFORE, rng, shift=(3.0, 1.5)), run_of("b", BEFORE, rng, shift=(3.0, 1.5))]
    )
    assert not report.changed and not any(r["accepted"] for r in report.runs)


def test_a_run_within_the_agreement_limit_is_accepted_when_the_limit_is_lowered(parent, rng):
    shifted = run_of("s", BEFORE, rng, shift=(3.0, 1.5))
    _, strict = _update(parent, [shifted])
    _, lax = _update(parent, [shifted], UpdateRules(min_agreement=0.0))
    assert not strict.runs[0]["accepted"] and lax.runs[0]["accepted"]


def test_the_partial_rebuild_equals_a_full_rebuild(parent, rng):
    world = dict(_without("box"), plant=(9.5, 5.0, "QS", "green potted plant"), cone=(6.0, 2.0, "QS", "orange cone"))
    updated, report = _update(parent, [run_of(f"u{i}", world, rng) for i in range(2)])
    assert report.changed
    cfg = config()
    full = semantic_map_from_landmarks(
        room_map(), updated.landmarks, cfg, load_encoder(cfg.encoder), "lab", progress=False, camera=CAMERA
    )
    strings = np.array(updated.strings, dtype=object)[updated.string_index]
    assert list(strings) == list(np.array(full.strings, dtype=object)[full.string_index])
    assert np.allclose(updated.class_vectors, full.class_vectors)
    assert sorted(updated.strings) == sorted(full.strings)
    assert 0 < report.cells_recomputed <= report.cells_total
    assert report.strings_encoded <= len(set(updated.strings) - set(parent.strings))


def test_only_cells_whose_camera_sees_a_change_are_recomputed(parent):
    landmarks = list(parent.landmarks)
    moved = landmarks[0]
    landmarks[0] = type(moved)(**{**moved.to_dict(), "x": moved.x + 0.5})
    cfg = config()
    report = ChangeReport()
    updated = update_semantic_map(parent, landmarks, room_map(), cfg, load_encoder(cfg.encoder), report=report)
    spots = np.array([[moved.x, moved.y], [moved.x + 0.5, moved.y]])
    seeing = visible_landmarks(parent.grid.xy, parent.grid.heading_bins, spots, room_map(), 80.5, 10.0)
    assert report.cells_recomputed == np.unique(seeing.cell).size < report.cells_total
    untouched = np.setdiff1d(np.arange(parent.n_cells), seeing.cell)
    old = np.array(parent.strings, dtype=object)[parent.string_index[untouched]]
    new = np.array(updated.strings, dtype=object)[updated.string_index[untouched]]
    assert list(old) == list(new)


def test_a_landmark_the_mapping_run_hardly_saw_is_not_retired(rng):
    weak = semantic_map_of(BEFORE)
    for landmark in weak.landmarks:
        if landmark.label == "brown cardboard box":
            landmark.n_observations = 4
    world = _without("box")
    _, report = _update(weak, [run_of(f"u{i}", world, rng) for i in range(3)])
    assert report.retired == []
    _, lowered = _update(weak, [run_of(f"u{i}", world, rng) for i in range(3)], UpdateRules(min_sightings_to_retire=3))
    assert [r["label"] for r in lowered.retired] == ["brown cardboard box"]


def test_the_parent_map_is_not_modified(parent, rng):
    before = (list(parent.strings), parent.string_index.copy(), [lm.to_dict() for lm in parent.landmarks])
    _update(parent, [run_of(f"u{i}", _without("box"), rng) for i in range(2)])
    assert parent.strings == before[0] and np.array_equal(parent.string_index, before[1])
    assert [lm.to_dict() for lm in parent.landmarks] == before[2] and parent.lineage == []


def test_bad_rules_and_mismatched_runs_are_clear_errors(rng):
    with pytest.raises(SemanticMapError, match="static_min_runs"):
        UpdateRules(min_runs=3, static_min_runs=2)
    with pytest.raises(SemanticMapError, match="frames but"):
        RunPoses("r", run_of("r", BEFORE, rng).sightings, np.zeros((3, 3)), np.ones(3, bool), np.zeros(3))


def test_matching_the_runs_together_decides_what_each_run_alone_decides(parent, rng):
    """update_map matches all runs' sightings in one pass; the evidence and the changes are those of
    :func:`run_evidence` run by run."""
    world = dict(_without("box"), plant=(9.5, 5.0, "QS", "green potted plant"), cone=(6.0, 2.0, "QS", "orange cone"))
    runs = [run_of(f"u{i}", world, rng, listing=LISTING, pose_noise=POSE_NOISE) for i in range(3)]
    runs.append(run_of("wrong", world, rng, shift=(3.0, 1.5)))
    cfg, rules = config(), UpdateRules()
    updated, report = _update(parent, runs)
    alone, offset, frame_runs = [], 0, []
    for run in runs:
        alone.append(run_evidence(run, parent.landmarks, room_map(), 80.5, cfg, rules, "lab", first_frame=offset))
        frame_runs.append((offset, offset + run.n_frames))
        offset += run.n_frames
    assert report.runs == [e.summary() for e in alone]
    landmarks, decided = decide_changes(parent.landmarks, alone, frame_runs, cfg, rules, "lab")
    assert (decided.added, decided.moved, decided.retired) == (report.added, report.moved, report.retired)
    assert [lm.to_dict() for lm in landmarks] == [lm.to_dict() for lm in updated.landmarks]
    assert report.changed


def _reference_matches(detections, landmarks, cfg, domain):
    """Every (sighting, landmark) within 1 m where the sighting's text and class name one object with the
    landmark's label or a frequent variant, judged pair by pair."""
    from vlmgloc.semantic.landmarks import same_object_pairs
    from vlmgloc.semantic.update import MAX_VARIANTS

    expected = []
    for i in range(len(detections)):
        for j, landmark in enumerate(landmarks):
            if np.hypot(*(detections.xy[i] - [landmark.x, landmark.y])) > 1.0:
                continue
            names = list(dict.fromkeys([landmark.label, *landmark.variants[:MAX_VARIANTS]]))
            pairs = np.array([[0, k + 1] for k in range(len(names))])
            item_texts = [detections.texts[i], *names]
            item_classes = [detections.classes[i], *[landmark.cls] * len(names)]
            if same_object_pairs(pairs, item_texts, item_classes, domain, cfg).any():
                expected.append((i, j))
    return expected


def test_sightings_match_the_landmarks_that_one_of_their_names_names_within_the_radius(parent, rng):
    """_matches against a pair-by-pair reference (:func:`_reference_matches`)."""
    from vlmgloc.semantic.detections import Detections
    from vlmgloc.semantic.update import _matches

    cfg = config().semantic_map
    landmarks = list(parent.landmarks)
    landmarks[0] = type(landmarks[0])(**{**landmarks[0].to_dict(), "variants": ["yellow cabinet", "steel locker"]})
    texts = [lm.label for lm in landmarks] + ["yellow cabinet", "steel locker", "orange cone", "grey bookshelf"]
    classes = [lm.cls for lm in landmarks] + [landmarks[0].cls, None, None, landmarks[3].cls]
    near = [*range(len(landmarks)), 0, 0, 4, 3]  # the landmark each text is sighted around
    picks = rng.integers(0, len(texts), 300)
    centre = np.array([[landmarks[near[i]].x, landmarks[near[i]].y] for i in picks])
    xy = centre + rng.normal(0.0, 0.8, (300, 2))
    detections = Detections(
        xy, [texts[i] for i in picks], ["QS"] * 300, [classes[i] for i in picks], np.arange(300), np.zeros(300, int)
    )
    det, lm = _matches(detections, landmarks, 1.0, cfg)
    expected = _reference_matches(detections, landmarks, cfg, "lab")
    assert list(zip(det.tolist(), lm.tolist())) == expected and len(expected) > 50
    assert any(detections.texts[i] == "steel locker" for i, _ in expected)  # matched by a variant


def test_matching_skips_only_pairs_that_share_no_word(rng):
    """A shelf of products a few centimetres apart: each sighting lies near every landmark, most of which
    share no word of its product name (skipped before the names are compared); a product whose name is
    all stop words ("The One") shares none either and is matched by its very text; a brand or category a
    neighbour shares does not make it the same product (only the name is compared)."""
    from vlmgloc.semantic.detections import Detections
    from vlmgloc.semantic.landmarks import Landmark
    from vlmgloc.semantic.update import _matches

    cfg = config().semantic_map
    products = [
        ("Whole Milk, Dairyland, Dairy", "Dairy"),
        ("Skim Milk, Dairyland, Dairy", "Dairy"),
        ("Greek Yogurt, Dairyland, Dairy", "Dairy"),
        ("The One, Acme, Snacks", "Snacks"),
        ("Lime Pickle, Ahmed, Spices", "Spices"),
        ("Mango Pickle, Ahmed, Spices", None),
    ]
    landmarks = [
        Landmark(j, 0.1 * j, 0.0, text, None, cls, 10, [text, "Milk, Other, Dairy"] if j == 1 else [text], [10])
        for j, (text, cls) in enumerate(products)
    ]
    texts = [t for t, _ in products] + ["Whole Milk, Other, Snacks", "Pickle, Ahmed, Spices", "Cola, Dairyland, Dairy"]
    classes = [c for _, c in products] + ["Snacks", "Spices", "Dairy"]
    picks = rng.integers(0, len(texts), 200)
    xy = rng.uniform(-0.3, 0.8, (200, 2))
    detections = Detections(
        xy,
        [texts[i] for i in picks],
        [None] * 200,
        [classes[i] for i in picks],
        np.arange(200),
        np.zeros(200, int),
        "grocery",
    )
    det, lm = _matches(detections, landmarks, 1.0, cfg)
    expected = _reference_matches(detections, landmarks, cfg, "grocery")
    assert list(zip(det.tolist(), lm.tolist())) == expected
    pairs = {(detections.texts[i], landmarks[j].label) for i, j in expected}
    assert ("The One, Acme, Snacks", "The One, Acme, Snacks") in pairs
    assert not any(text.startswith("Cola") for text, _ in pairs)  # shares only the brand and category
    assert not any(label.startswith("Greek") and not text.startswith("Greek") for text, label in pairs)
    # the same product name in another category is not the product (classes disagree: skipped unjudged);
    # a landmark of no class is judged by the name alone
    assert ("Whole Milk, Other, Snacks", "Whole Milk, Dairyland, Dairy") not in pairs
    assert ("Whole Milk, Dairyland, Dairy", "Whole Milk, Dairyland, Dairy") in pairs
    assert ("Pickle, Ahmed, Spices", "Mango Pickle, Ahmed, Spices") in pairs


def test_runs_sure_counts_the_runs_with_enough_distinct_frames_per_label():
    """Worked by hand: label 0 has frames {1, 2} in run 0 (sure at 2) and {5} in run 1 (a repeated
    frame counts once); label 1 has {3} in run 0 and {6, 7} in run 1; label 2 has none."""
    from vlmgloc.semantic.update import _runs_sure

    label = np.array([0, 0, 0, 0, 1, 1, 1])
    runs = np.array([0, 0, 1, 1, 0, 1, 1])
    frames = np.array([1, 2, 5, 5, 3, 6, 7])
    assert _runs_sure(label, 3, runs, frames, 2).tolist() == [1, 1, 0]
    assert _runs_sure(label, 3, runs, frames, 1).tolist() == [2, 2, 0]
    assert _runs_sure(label, 3, runs, frames, 3).tolist() == [0, 0, 0]
    assert _runs_sure(label[:0], 2, runs[:0], frames[:0], 1).tolist() == [0, 0]
