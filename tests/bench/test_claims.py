"""The claims: their verdicts, pooled and per task, the verdicts the seeds change, the size of a
small gap, and the sensitivity to settings."""

from dataclasses import replace

import pytest

from pocr_bench.bench import claims
from pocr_bench.bench.claims import claims_markdown, pooled_verdicts, setting_label
from pocr_bench.bench.claims import verdicts as claim_verdicts
from pocr_bench.registry import POLICIES


def test_a_verdict_the_seeds_change_is_listed():
    """Every seed 6 points better on 50 rollouts, but one seed 40 points worse: the rollouts
    alone find a gap; with the seeds resampled it is inconclusive, and claims.md says so."""
    rows = []
    for task in ("t1", "t2"):
        rows += _rows("pocr/gt-effnet", [30, 30, 30], task=task) + _rows(
            "pocr/gt-none", [27, 27, 27], task=task
        )
    rows += _rows("pocr/gt-effnet", [40, 40, 5], task="t3") + _rows("pocr/gt-none", [10, 10, 25], task="t3")
    text = claims_markdown(rows)
    section = text.split("## Verdicts the seeds' resampling changes")[1].split("## Per task")[0]
    (pooled,) = [p for p in pooled_verdicts(rows) if p.claim.worse == "pocr/gt-none"]
    assert pooled.rollouts_only_verdict == "holds" and pooled.verdict == "inconclusive"
    assert "pooled over 3 tasks: **holds** → **inconclusive**" in section


def _rows(method, successes_per_seed, novel=None, task="pick_up_cup"):
    rows = []
    for seed, wins in enumerate(successes_per_seed):
        row = {
            "task": task,
            "method": method,
            "seed": seed,
            "status": "done",
            "final_rollouts": [1] * wins + [0] * (50 - wins),
        }
        if novel is not None:
            row["novel_final_rollouts"] = [1] * novel[seed] + [0] * (50 - novel[seed])
        rows.append(row)
    return rows


def test_claim_verdicts_follow_the_interval():
    rows = _rows("pocr/gt-effnet", [45, 44, 46], novel=[44, 43, 45]) + _rows(
        "effnet", [10, 12, 9], novel=[2, 3, 1]
    )
    rows += _rows("pocr/gt-none", [45, 46, 44])
    verdicts = {(v.claim.better, v.claim.worse): v for v in claim_verdicts(rows)}
    assert verdicts[("pocr/gt-effnet", "effnet")].verdict == "holds"
    assert verdicts[("pocr/gt-effnet", "pocr/gt-none")].verdict == "inconclusive"
    # (vi): flat drops by about 8 of 50, POCR by 1: the claim holds.
    assert verdicts[("effnet", "pocr/gt-effnet")].verdict == "holds"
    # Flat at 4 % in distribution cannot drop by more than 4 points: untestable, said so.
    floored = _rows("pocr/gt-effnet", [45, 44, 46], novel=[40, 39, 41]) + _rows(
        "effnet", [2, 2, 2], novel=[2, 2, 2]
    )
    (drop,) = [v for v in claim_verdicts(floored) if v.claim.novel]
    assert drop.verdict == "untestable"
    assert "**untestable** (`effnet` at 4 % in distribution)" in claims_markdown(floored)
    reversed_rows = _rows("pocr/gt-effnet", [5, 6, 4]) + _rows("effnet", [40, 41, 42])
    assert {v.verdict for v in claim_verdicts(reversed_rows)} == {"does not hold"}
    # A clear difference under the rollouts alone that one seed contradicts is not a verdict.
    split = _rows("pocr/gt-effnet", [45, 45, 10]) + _rows("effnet", [10, 10, 20])
    (claim,) = [v for v in claim_verdicts(split) if v.claim.worse == "effnet" and not v.claim.novel]
    assert claim.difference.rollouts_low > 0 and claim.verdict == "inconclusive"
    text = claims_markdown(
        rows,
        [
            {
                "task": "pick_up_cup",
                "where": "felzenszwalb",
                "screening": True,
                "frames": 60,
                "binding_accuracy": 0.95,
                "fg_ari_mean": 0.89,
                "objects": {"target_cup": {"visible": 60, "missed": 3, "misbound": 0}},
            },
            # Unscreened, not the pipeline as the paper runs it: shown, but not in the overall figure.
            {
                "task": "pick_up_cup",
                "where": "felzenszwalb",
                "screening": False,
                "frames": 60,
                "binding_accuracy": 0.50,
                "fg_ari_mean": 0.61,
                "objects": {
                    "target_cup": {"visible": 60, "missed": 30, "misbound": 0},
                    "distractor_cup": {"visible": 50, "missed": 0, "misbound": 10},
                },
            },
        ],
    )
    assert "**holds**" in text and "95.0 %" in text and "near (within 5 points)" in text
    assert "| felzenszwalb | on | 60 | 95.0 % | 0.890 | target_cup 5 % |" in text
    assert "| felzenszwalb | off | 60 | 50.0 % | 0.610 | target_cup 50 % |" in text
    assert "**95.0 %** over 60 frames" in text


def test_pooled_verdicts_name_the_tasks_that_disagree():
    rows = []
    for task, (better, worse) in {"t1": (45, 10), "t2": (44, 12), "t3": (20, 21)}.items():
        rows += _rows("pocr/gt-effnet", [better] * 3, task=task) + _rows("effnet", [worse] * 3, task=task)
    (pooled,) = [p for p in pooled_verdicts(rows) if p.claim.worse == "effnet" and not p.claim.novel]
    assert pooled.verdict == "holds" and pooled.pooled_tasks == ("t1", "t2", "t3")
    assert [v.task for v in pooled.disagreeing] == ["t3"]
    text = claims_markdown(rows)
    assert "## Pooled over tasks" in text and "`t3` (inconclusive)" in text


def test_the_drop_claim_is_untestable_only_when_every_flat_side_is_on_the_floor():
    gt = _rows("pocr/gt-effnet", [45, 44, 46], novel=[44, 43, 45])
    floor = _rows("effnet", [2, 2, 2], novel=[2, 2, 2])
    text = claims_markdown(gt + floor)
    assert "(vi) over its flat sides: untestable: every flat side (`effnet`)" in text
    # Scratch off the floor, dropping by 10 of 50 against POCR's 1: the claim is tested on it.
    scratch = _rows("scratch", [30, 31, 29], novel=[20, 21, 19])
    text = claims_markdown(gt + floor + scratch)
    assert "(vi) over its flat sides: **holds** against `scratch` for `pocr/gt-effnet`" in text


def test_a_claim_is_tested_again_under_another_setting_beside_the_study_s():
    study = {"what": {"pca_dims": 4}, "train": {"steps": 3000}}
    rows = _rows("pocr/gt-effnet", [45, 44, 46]) + _rows("pocr/gt-none", [45, 46, 44])
    for row in rows:
        row["config"] = study
    whole = _rows("pocr/gt-effnet", [30, 31, 29])  # the whole embedding, say: 15 points lower
    for row in whole:
        row["config"] = {"what": {"pca_dims": 0}, "train": {"steps": 3000}}
    label = setting_label(whole, rows)
    assert label == "what.pca_dims = 0 (4 in this run)"
    text = claims_markdown(rows, sensitivity={label: whole})
    section = text.split("## Sensitivity to settings")[1]
    lines = [line for line in section.splitlines() if "`pocr/gt-effnet` − `pocr/gt-none`" in line]
    assert len(lines) == 2
    assert "| this run's (1 × 3) |" in lines[0] and "**inconclusive** |" in lines[0]
    assert f"| {label} (1 × 3) |" in lines[1] and "**does not hold** |" in lines[1]
    # Another setting run on fewer seeds is compared with this run's on those seeds alone, and a
    # setting added after this run's rows were recorded (absent from them) is no difference.
    one_seed = [whole[0] | {"config": whole[0]["config"] | {"evaluation": {"parallel_episodes": 1}}}]
    assert setting_label(one_seed, rows) == label
    section = claims_markdown(rows, sensitivity={label: one_seed}).split("## Sensitivity to settings")[1]
    lines = [line for line in section.splitlines() if "`pocr/gt-effnet` − `pocr/gt-none`" in line]
    assert "| this run's (1 × 1) |" in lines[0] and "0.0 [" in lines[0]  # seed 0: 45 − 45 of 50
    # Claims that no variant's method takes part in are not repeated.
    assert "effnet` − `effnet" not in section and "(iii)" not in section


def test_a_partial_sweep_under_another_setting_never_borrows_this_run_s_rows_of_a_method_it_changes():
    """The variant has `pocr/gt-effnet` on t1 only, but another of its methods on t2 too: on t2 the
    GT claim has no variant row for its changed side, so neither line tests it there (this run's
    row of that side, under this run's setting, must not stand in for it)."""
    rows = []
    for task in ("t1", "t2"):
        rows += _rows("pocr/gt-effnet", [45, 44, 46], task=task) + _rows(
            "pocr/gt-none", [20, 21, 19], task=task
        )
        rows += _rows("pocr/felzenszwalb-effnet", [40, 40, 40], task=task)
    variant = _rows("pocr/gt-effnet", [10, 11, 9], task="t1")
    variant += _rows("pocr/felzenszwalb-effnet", [5, 5, 5], task="t1") + _rows(
        "pocr/felzenszwalb-effnet", [5, 5], task="t2"
    )
    rows, variant = _under({"what": {"pca_dims": 4}}, rows), _under({"what": {"pca_dims": 0}}, variant)
    section = claims_markdown(rows, sensitivity={"what.pca_dims = 0 (4 in this run)": variant}).split(
        "## Sensitivity to settings"
    )[1]
    lines = [line for line in section.splitlines() if "`pocr/gt-effnet` − `pocr/gt-none`" in line]
    assert len(lines) == 2
    for line in lines:
        assert "`t1`" in line and "`t2`" not in line
        assert "(5 of 2 × 3)" in line  # t2 on two seeds: five of the six cells
    assert "**does not hold**" in lines[1]  # t1 under the variant: 10 against 20 of 50
    # (iv) sets two changed sides against each other: tested again where the variant has both, t1.
    gap = [line for line in section.splitlines() if "`pocr/gt-effnet` − `pocr/felzenszwalb-effnet`" in line]
    assert gap and all("`t1`" in line and "`t2`" not in line for line in gap)


def test_the_small_gap_claim_has_a_verdict_on_its_size_beside_the_paper_s():
    near = _rows("pocr/gt-effnet", [46, 45, 46]) + _rows("pocr/felzenszwalb-effnet", [44, 45, 44])
    far = _rows("pocr/gt-effnet", [48, 49, 48]) + _rows("pocr/felzenszwalb-effnet", [20, 22, 21])
    sizes = {}
    for name, rows in (("near", near), ("far", far)):
        (v,) = [v for v in claim_verdicts(rows) if v.claim.key == "iv"]
        sizes[name] = (v.verdict, v.size_verdict)
    assert sizes == {"near": ("inconclusive", "small"), "far": ("holds", "not small")}
    assert "size: **not small** (within ±10 points; the paper's gap: 3.4)" in claims_markdown(far)


def _under(config: dict, rows: list[dict]) -> list[dict]:
    """The rows, recorded under ``config``."""
    return [row | {"config": config} for row in rows]


def _retested(base, label, variant) -> set[str]:
    """The claims tested again under ``label``'s setting with ``variant``'s rows: `better` − `worse`."""
    section = claims_markdown(base, sensitivity={label: variant}).split("## Sensitivity to settings")[1]
    return {line.split("|")[1].split(":")[-1].strip() for line in section.splitlines() if label in line}


def test_a_setting_is_tested_like_for_like_both_sides_under_it_or_unchanged_by_it():
    base = _under(
        {"what": {"pca_dims": 4}},
        _rows("pocr/gt-effnet", [45, 44, 46])
        + _rows("pocr/gt-none", [45, 46, 44])
        + _rows("effnet", [10, 12, 9]),
    )
    slots_16 = _under({"what": {"pca_dims": 16}}, _rows("pocr/gt-effnet", [30, 31, 29]))
    flat_16 = _under({"what": {"pca_dims": 16}}, _rows("effnet", [20, 21, 22]))
    label = setting_label(slots_16, base)

    # Slots at 16 components against flat at 4 would mix settings: (i) waits for flat at 16;
    # boxes alone have no embedding, so (ii) is like for like already.
    assert _retested(base, label, slots_16) == {"`pocr/gt-effnet` − `pocr/gt-none`"}
    assert "`pocr/gt-effnet` − `effnet`" in _retested(base, label, slots_16 + flat_16)


def test_the_demo_count_claims_compare_gains_and_the_other_claims_read_the_main_count():
    rows = []
    for method, at_10, at_100 in (("pocr/gt-effnet", 10, 45), ("effnet", 8, 12), ("pocr/gt-none", 10, 44)):
        for demos, wins in ((10, at_10), (100, at_100)):
            for row in _rows(method, [wins] * 3):
                rows.append(row | {"demos": demos})
    found = {(v.claim.key, v.claim.better, v.claim.worse): v for v in claim_verdicts(rows)}
    gain = found[("demos", "pocr/gt-effnet", "effnet")]
    assert gain.difference.mean == pytest.approx((45 - 10 - (12 - 8)) / 50) and gain.verdict == "holds"
    # Every other claim reads the 100-demo rows alone (not a seed's 10-demo row in its place).
    assert found[("i", "pocr/gt-effnet", "effnet")].better.mean == pytest.approx(45 / 50)
    assert found[("ii", "pocr/gt-effnet", "pocr/gt-none")].difference.mean == pytest.approx(1 / 50)


def test_the_vima_ablation_says_which_part_makes_vima_s_lead():
    """The trained crop CNN carries the lead whichever policy it sits in; the transformer and
    attention on frozen slots add nothing: the section says so, part by part."""
    rows = []
    for task in ("t1", "t2"):
        for method, wins in (
            ("vima/gt", [45, 46, 44]),
            ("pocr/gt-crops", [44, 45, 45]),
            ("vima/gt-effnet", [20, 21, 19]),
            ("pocr/gt-effnet/attention", [21, 19, 20]),
            ("pocr/gt-effnet", [20, 20, 21]),
        ):
            rows += _rows(method, wins, task=task)
    section = claims_markdown(rows).split("## VIMA-GT against POCR, part by part")[1]
    verdict = {line.split("|")[1].strip(): line.split("|")[6].strip() for line in section.splitlines()[6:]}
    assert verdict["VIMA's trained crop CNN over the frozen embedding, in POCR's slot MLP"] == "**holds**"
    assert verdict["VIMA's trained crop CNN over the frozen embedding, in VIMA's transformer"] == "**holds**"
    assert (
        verdict["VIMA's tokens and transformer over POCR's MLP, on the same frozen slots"]
        == "**inconclusive**"
    )
    assert len(verdict) == 4
    # The whole difference is the (VIMA) claim's, not repeated among the parts.
    (whole,) = [
        p for p in pooled_verdicts(rows) if (p.claim.better, p.claim.worse) == ("pocr/gt-effnet", "vima/gt")
    ]
    assert whole.verdict == "does not hold"
    # The study's rows alone (no ablation rows): the section is left out, the VIMA claim stays.
    study = [r for r in rows if r["method"] in ("vima/gt", "pocr/gt-effnet")]
    assert "part by part" not in claims_markdown(study) and "POCR beats VIMA" in claims_markdown(study)


def test_claim_i_is_tested_again_with_bc_rnn_on_both_sides():
    rows = _rows("pocr/gt-effnet/rnn", [40, 41, 42]) + _rows("effnet/rnn", [10, 11, 9])
    found = {(v.claim.key, v.claim.better, v.claim.worse): v for v in claim_verdicts(rows)}
    verdict = found[("i-rnn", "pocr/gt-effnet/rnn", "effnet/rnn")]
    assert verdict.verdict == "holds" and verdict.difference.mean == pytest.approx(31 / 50)
    assert ("i", "pocr/gt-effnet", "effnet") not in found  # the MLP rows are not these


def test_a_setting_added_later_is_named_against_its_default_where_the_study_s_rows_lack_it():
    """The study's rows were recorded before `train.max_grad_norm` existed (they ran at its
    default, 0); rows that set it are labelled by it, not as the same configuration."""
    study = [{"config": {"train": {"steps": 3000}}}]
    clipped = [{"config": {"train": {"steps": 3000, "max_grad_norm": 1.0}}}]
    assert setting_label(clipped, study) == "train.max_grad_norm = 1.0 (0.0 in this run)"
    at_default = [{"config": {"train": {"steps": 3000, "max_grad_norm": 0.0}}}]
    assert setting_label(at_default, study) == "the same configuration"


def test_a_cnn_setting_leaves_the_methods_without_that_cnn_as_they_are():
    """A from-scratch CNN's input size changes the methods whose policy has such a CNN and no
    other: slot Scratch at another size is tested against the frozen "what" at this run's (which
    has none), but not against flat Scratch left at this run's size (whose CNN reads it)."""
    base = _under(
        {"policy": {"scratch_image_size": 64}},
        _rows("pocr/gt-effnet", [45, 44, 46])
        + _rows("pocr/gt-scratch", [40, 41, 39])
        + _rows("scratch", [10, 12, 9]),
    )
    base += _under(
        {"policy": {"scratch_image_size": 64}},
        _rows("vima/gt", [45, 45, 45]) + _rows("pocr/felzenszwalb-effnet", [30, 30, 30]),
    )
    slots_32 = _under({"policy": {"scratch_image_size": 32}}, _rows("pocr/gt-scratch", [30, 31, 29]))
    flat_32 = _under({"policy": {"scratch_image_size": 32}}, _rows("scratch", [5, 6, 4]))
    label = setting_label(slots_32, base)
    assert label == "policy.scratch_image_size = 32 (64 in this run)"

    assert _retested(base, label, slots_32) == {"`pocr/gt-effnet` − `pocr/gt-scratch`"}
    assert _retested(base, label, flat_32) == {"`pocr/felzenszwalb-effnet` − `scratch`"}
    assert "`pocr/gt-effnet` − `vima/gt`" not in _retested(
        base, label, slots_32 + flat_32
    )  # no side in the variant


def test_a_plugin_s_policy_that_names_no_cnn_setting_is_taken_to_read_them(monkeypatch):
    """Nothing says what a plugin's policy builds, so a CNN setting is not taken to leave it as it
    is unless it names the settings it reads (as the built-in ones do)."""
    slot_mlp = POLICIES.get("slot_mlp")
    assert claims._leaves_as_it_is("policy.scratch_image_size", "pocr/gt-effnet")  # built-in
    says_nothing = {k: v for k, v in slot_mlp.info.items() if k != "reads"}
    plugin = replace(slot_mlp, info=says_nothing | {"plugin": "toy 1.0"})
    monkeypatch.setattr(claims.POLICIES, "get", lambda name: plugin)
    assert not claims._leaves_as_it_is("policy.scratch_image_size", "pocr/gt-effnet")
    plugin = replace(slot_mlp, info=says_nothing | {"plugin": "toy 1.0", "reads": ()})
    assert claims._leaves_as_it_is("policy.scratch_image_size", "pocr/gt-effnet")
