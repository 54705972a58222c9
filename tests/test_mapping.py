"""Choosing among the candidate SfM models by their agreement with the verified pairs (vict.recon.mapping)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vict.recon.mapping import Candidate, drop_unconfirmed_frames, select_model, two_view_rotation_residual


class _Pose:
    def __init__(self, T):
        self._T = T

    def matrix(self):
        return self._T[:3]


class _Image:
    def __init__(self, name, T):
        self.name, self._T = name, T

    def cam_from_world(self):
        return _Pose(self._T)


class _Model:
    """The few pycolmap.Reconstruction methods the selection reads."""

    def __init__(self, rotations):
        self._images = {}
        for i, (name, R) in enumerate(rotations.items(), start=1):
            T = np.eye(4)
            T[:3, :3] = R
            self._images[i] = _Image(name, T)

    def num_reg_images(self):
        return len(self._images)

    def compute_num_observations(self):
        return 100 * len(self._images)

    def reg_image_ids(self):
        return list(self._images)

    def image(self, i):
        return self._images[i]


def _about_y(deg):
    return Rotation.from_euler("y", deg, degrees=True).as_matrix()


# A camera turning 1 degree a frame; the pairs saw exactly that.
NAMES = [f"frame_{i:03d}.png" for i in range(10)]
TRUE = {n: _about_y(i) for i, n in enumerate(NAMES)}
PAIRS = {(a, b): _about_y(j - i) for i, a in enumerate(NAMES) for j, b in enumerate(NAMES) if 0 < j - i <= 3}


def test_residual_is_zero_for_the_pairs_own_rotations_and_grows_with_an_error():
    residual, pairs = two_view_rotation_residual(_Model(TRUE), PAIRS)
    assert residual < 1e-5 and pairs == len(PAIRS)  # arccos near 1 resolves ~1e-7 degrees
    bent = {n: _about_y(3 * i) for i, n in enumerate(NAMES)}  # turns 3 degrees a frame: 2 too many
    residual, pairs = two_view_rotation_residual(_Model(bent), PAIRS)
    assert pairs == len(PAIRS)
    expected = np.mean([2 * (int(b[6:9]) - int(a[6:9])) for a, b in PAIRS])
    assert abs(residual - expected) < 1e-6


def test_the_model_the_pairs_agree_with_is_kept_whatever_its_place():
    bent = {n: _about_y(3 * i) for i, n in enumerate(NAMES)}
    candidates = [Candidate("incremental", 0, {0: _Model(bent)}), Candidate("incremental", 1, {0: _Model(TRUE)}),
                  Candidate("global", 0, {0: _Model(bent)})]
    chosen = select_model(candidates, PAIRS)
    assert chosen is candidates[1]
    assert [c.registered for c in candidates] == [10, 10, 10] and candidates[0].residual_deg > 1


def test_a_global_model_replaces_the_incremental_ones_only_when_clearly_closer_to_the_pairs():
    from vict.recon.mapping import GLOBAL_MARGIN_DEG

    def turning(deg_per_frame):
        return _Model({n: _about_y(deg_per_frame * i) for i, n in enumerate(NAMES)})

    mean_gap = np.mean([int(b[6:9]) - int(a[6:9]) for a, b in PAIRS])  # 1.92 frames
    # the incremental seed turns 1.2 degrees a frame: 0.38 degrees off the pairs on average
    candidates = [Candidate("incremental", 0, {0: turning(1.2)}), Candidate("global", 0, {0: turning(1.0)})]
    assert select_model(candidates, PAIRS) is candidates[1]
    assert abs(candidates[1].gain_deg - 0.2 * mean_gap) < 1e-5
    assert candidates[1].summary()["gain_deg"] == round(candidates[1].gain_deg, 4)
    # 1.05 degrees a frame: the global model is closer, by 0.1 degrees, within the margin
    assert 0.05 * mean_gap < GLOBAL_MARGIN_DEG < 0.2 * mean_gap
    candidates = [Candidate("incremental", 0, {0: turning(1.05)}), Candidate("global", 0, {0: turning(1.0)})]
    assert select_model(candidates, PAIRS) is candidates[0] and abs(candidates[1].gain_deg - 0.05 * mean_gap) < 1e-5
    # without an incremental model the global one is kept
    candidates = [Candidate("incremental", 0, {}), Candidate("global", 0, {0: turning(1.05)})]
    assert select_model(candidates, PAIRS) is candidates[1] and candidates[1].gain_deg is None


def test_a_model_that_drops_most_frames_is_not_chosen_for_agreeing():
    few = {n: TRUE[n] for n in NAMES[:7]}  # 7 of the best's 10 frames: under 80%
    bent = {n: _about_y(1.2 * i) for i, n in enumerate(NAMES)}
    candidates = [Candidate("incremental", 0, {0: _Model(bent)}), Candidate("incremental", 1, {0: _Model(few)})]
    assert select_model(candidates, PAIRS) is candidates[0]


def test_without_pair_rotations_the_most_registered_model_is_kept_and_no_model_gives_none():
    candidates = [Candidate("incremental", 0, {0: _Model({n: TRUE[n] for n in NAMES[:9]})}),
                  Candidate("incremental", 1, {0: _Model(TRUE)})]
    assert select_model(candidates, {}) is candidates[1]
    assert select_model([Candidate("incremental", 0, {}), Candidate("global", 0, {})], PAIRS) is None


def test_a_model_with_too_little_support_is_no_model():
    sparse = _Model(TRUE)
    sparse.compute_num_observations = lambda: 2 * len(NAMES)  # 2 points a frame: what noise images gave
    chosen = select_model([Candidate("global", 0, {0: sparse})], PAIRS)
    assert chosen is None


def _synthetic_model(frames=12):
    import pycolmap

    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_frames_per_rig, options.num_points3D = 1, frames, 200
    return pycolmap.synthesize_dataset(options)


def _names(rec):
    return sorted(rec.image(i).name for i in rec.reg_image_ids())


def test_the_global_model_keeps_only_frames_an_incremental_mapper_registered():
    import pycolmap

    full = _synthetic_model()
    names = _names(full)
    seed0, seed1 = pycolmap.Reconstruction(full), pycolmap.Reconstruction(full)
    for rec, gone in ((seed0, names[-4:]), (seed1, names[-3:])):  # seed 1 registered one frame more
        for i in list(rec.reg_image_ids()):
            if rec.image(i).name in gone:
                rec.deregister_frame(rec.image(i).frame_id)
    candidates = [Candidate("incremental", 0, {0: seed0}), Candidate("incremental", 1, {0: seed1}),
                  Candidate("global", 0, {0: pycolmap.Reconstruction(full)})]
    drop_unconfirmed_frames(candidates)
    glob = candidates[2]
    assert glob.dropped == names[-3:] and _names(glob.largest) == names[:-3]
    assert glob.summary()["dropped"] == names[-3:]
    assert candidates[0].dropped == [] and _names(candidates[0].largest) == names[:-4]  # incremental ones untouched
    # every point the model keeps is still seen twice or more; its 200 points lost only observations
    assert min(p.track.length() for p in glob.largest.points3D.values()) >= 2


def test_without_an_incremental_model_the_global_one_is_left_whole():
    import pycolmap

    full = _synthetic_model()
    candidates = [Candidate("incremental", 0, {}), Candidate("global", 0, {0: pycolmap.Reconstruction(full)})]
    drop_unconfirmed_frames(candidates)
    assert candidates[1].dropped == [] and candidates[1].largest.num_reg_images() == 12


def test_a_failed_mapper_worker_is_a_user_error_and_the_others_are_ended(tmp_path):
    """A worker that fails (here: a job file that is not one) stops the SfM with a message, not a hang."""
    import pytest

    from vict.errors import VictError
    from vict.recon.mapping import _run_workers

    jobs = []
    for k in range(3):
        (tmp_path / f"incremental_{k}").mkdir()
        jobs.append(tmp_path / f"incremental_{k}" / "job.pickle")
        jobs[-1].write_bytes(b"not a job")
    with pytest.raises(VictError, match=r"mapper worker for incremental_\d failed"):
        _run_workers(jobs, 2)
