"""The demo's touch line: the committed touch bench's best tactile row against DP, with the verdict
computed from the counts (not written into the code)."""
import json

from tacdex.demo import TOUCH_RESULT, touch_status


def _results(path, counts, extra=()):
    rows = [{"label": k, "successes": s, "n": 50} for k, s in [*counts.items(), *extra]]
    path.write_text(json.dumps({"table_I": rows}))
    return path


def test_the_verdict_follows_the_counts(tmp_path):
    level = touch_status(_results(tmp_path / "a.json", {"ours": 27, "tdex": 33, "dp": 29, "privileged": 50}))
    assert "no tactile encoder beats DP yet" in level and "tdex 33/50" in level and "privileged 50/50" in level
    ahead = touch_status(_results(tmp_path / "b.json", {"ours": 45, "tdex": 33, "dp": 25}))
    assert "ours beats DP" in ahead and "p<0.001" in ahead.replace(" ", "")


def test_the_line_reads_the_committed_bench_or_says_where_it_is(tmp_path):
    assert "results/ridge" in touch_status(tmp_path / "missing.json")
    if TOUCH_RESULT.exists():  # in the repository: the committed run's rows
        assert "ours " in touch_status() and "dp " in touch_status()


def test_a_method_s_first_row_is_its_headline(tmp_path):
    line = touch_status(_results(tmp_path / "c.json", {"ours": 40, "dp": 25}, extra=[("ours", 20)]))
    assert "ours 40/50" in line and "ours 20/50" not in line
