"""common/tblog.py: scalars written with tensorboard's writer and read back with its EventAccumulator."""
import json
import math

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from common.tblog import TensorBoardLog, count_lease_starts, open_log


def read_scalars(logdir) -> dict[str, list[tuple[int, float]]]:
    """tag -> [(step, value), ...] of every scalar in the event files of `logdir`."""
    acc = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_learner_evaluation_and_intervention_tags_come_back_with_their_steps(tmp_path):
    tb = TensorBoardLog(tmp_path)
    stats = {"env_steps": 640, "updates_per_s": 12.5, "policy_lag": 1.5, "human": 40, "agent": 600,
             "learner_steps": 540, "losses": {"loss/critic": 0.25, "loss/actor": -3.0, "alpha": 0.5,
                                              "disc/acc_human": 0.75}}
    assert tb.learner_stats(stats) == 9
    assert tb.evaluation({"env_steps": 700, "return_mean": 123.5, "return_std": 4.0, "success_rate": 0.0,
                          "camera_losses": 2, "interventions": 60, "policy_version": 9}) == 5
    budget = {"used": 60, "human_steps": 10, "oracle_steps": 50, "demo_steps": 0, "total_env_steps": 710}
    tb.interventions([{"event": "start"}, {"event": "end"}, {"event": "start"}], budget)
    tb.close()
    s = read_scalars(tmp_path)
    assert s["learner/loss/critic"] == [(640, 0.25)] and s["learner/loss/actor"] == [(640, -3.0)]
    assert s["learner/alpha"] == [(640, 0.5)] and s["learner/disc/acc_human"] == [(640, 0.75)]
    assert s["learner/updates_per_s"] == [(640, 12.5)] and s["learner/replay/human"] == [(640, 40)]
    assert s["eval/return_mean"] == [(700, 123.5)] and s["eval/camera_losses"] == [(700, 2)]
    assert s["eval/success_rate"] == [(700, 0.0)]
    assert s["interventions/used"] == [(710, 60)] and s["interventions/leases"] == [(710, 2)]
    assert s["interventions/oracle_steps"] == [(710, 50)]


def test_values_that_are_not_finite_numbers_are_skipped_and_counted(tmp_path):
    tb = TensorBoardLog(tmp_path)
    written = tb.scalars({"a": math.nan, "b": "oops", "c": None, "d": math.inf, "e": 1.0}, step=3)
    tb.close()
    assert written == 1 and tb.skipped == 4 and tb.written == 1
    assert read_scalars(tmp_path) == {"e": [(3, 1.0)]}
    assert tb.scalars({"e": 2.0}, step=4) == 0  # closed: nothing more, no error


def test_no_events_no_scalars_and_an_unwritable_directory_gives_none(tmp_path):
    tb = TensorBoardLog(tmp_path / "tb")
    assert tb.interventions([], {"used": 1, "total_env_steps": 5}) == 0
    tb.close()
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert open_log(blocker / "sub") is None and open_log(None) is None


def test_lease_starts_are_counted_from_an_intervention_log(tmp_path):
    path = tmp_path / "interventions.jsonl"
    assert count_lease_starts(path) == 0
    path.write_text("".join(json.dumps({"event": e}) + "\n" for e in ("start", "end", "start", "expired"))
                    + '{"event": "sta')  # a torn last line
    assert count_lease_starts(path) == 2
