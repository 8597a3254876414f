"""Reading a demo file back: its attributes, its demos in order, each array's shape (damaged files
are refused in test_dataset.py)."""

import numpy as np
import pytest

from pocr_bench.demos.reader import read_demo_attributes, read_demos
from pocr_bench.errors import UsageError


def test_a_collected_file_reads_back_whole_or_its_first_demos(demos):
    attrs, episodes = read_demos(demos)
    assert read_demo_attributes(demos) == (attrs, 3)
    assert attrs["task"] == "pick_up_cup" and int(attrs["image_size"]) == 128
    assert [d.name for d in episodes] == ["demo_0", "demo_1", "demo_2"]
    for demo in episodes:
        frames = len(demo.rgb)
        assert demo.rgb.shape == (frames, 128, 128, 3) and demo.rgb.dtype == np.uint8
        assert demo.seg.shape == (frames, 128, 128) and demo.proprio.shape == (frames, 8)
        assert demo.actions.shape == (frames, 8) and demo.is_keyframe.shape == (frames,)
        assert demo.object_poses.shape[0] == frames and demo.object_poses.shape[2] == 7
    first = read_demos(demos, max_demos=1).demos
    assert len(first) == 1 and np.array_equal(first[0].actions, episodes[0].actions)


def test_a_missing_file_is_one_line_naming_it(tmp_path):
    with pytest.raises(UsageError, match="does not exist") as error:
        read_demo_attributes(tmp_path / "none.h5")
    assert str(tmp_path / "none.h5") in str(error.value) and "\n" not in str(error.value)
