"""The LeRobot dataset's features, as the writer declares them (the writing itself runs in
LeRobot's environment: test_export.py)."""

from pocr_bench.demos.lerobot_writer import STATE_NAMES, features


def test_the_features_declare_the_frames_state_masks_keyframes_and_actions():
    declared = features(96, {"1": "cup", "2": "robot"})
    assert declared["observation.images.front"]["shape"] == (3, 96, 96)
    assert declared["observation.segmentation"]["shape"] == (96, 96)
    assert declared["observation.segmentation"]["object_ids"] == {"1": "cup", "2": "robot"}
    assert declared["observation.state"]["names"] == declared["action"]["names"] == STATE_NAMES
    assert declared["action"]["shape"] == (len(STATE_NAMES),) == (8,)
    assert declared["observation.is_keyframe"] == {"dtype": "bool", "shape": (1,), "names": None}
