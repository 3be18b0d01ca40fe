"""The closed-loop rows picture: rates, intervals and p-values from closed_loop.json summaries."""
import json

import pytest

from tacdex.bench.rows_figure import Row, main, read_row


def _summary(tmp_path, name, k, n=50, method="ours"):
    p = tmp_path / f"{name}.json"
    p.write_text(json.dumps({"successes": k, "n": n, "method": method}))
    return p


def test_rows_figure_writes_a_picture_and_one_line_per_row(tmp_path, capsys):
    a, b = _summary(tmp_path, "a", 41), _summary(tmp_path, "b", 25)
    out = tmp_path / "rows.png"
    main([f"ours={a}", f"DP={b}", "--out", str(out), "--against", "ours"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert out.stat().st_size > 1000
    assert lines[0].startswith("ours: 41/50 (82%") and "p=" not in lines[0]
    assert lines[1].startswith("DP: 25/50") and "p=" in lines[1]


def test_a_row_without_a_label_or_an_unknown_reference_is_refused(tmp_path):
    a = _summary(tmp_path, "a", 3)
    with pytest.raises(ValueError, match="LABEL=PATH"):
        read_row(str(a))
    with pytest.raises(ValueError, match="LABEL=PATH"):
        read_row(f"ours={a},")
    with pytest.raises(ValueError, match="--against 'x'"):
        main([f"ours={a}", "--out", str(tmp_path / "r.png"), "--against", "x"])


def test_a_row_over_several_runs_pools_their_episodes(tmp_path):
    runs = [_summary(tmp_path, f"s{i}", k) for i, k in enumerate((41, 39, 35))]
    row = read_row("ours=" + ",".join(map(str, runs)))
    assert (row.label, row.successes, row.n, row.method, len(row.runs)) == ("ours", 115, 150, "ours", 3)


def test_the_json_is_the_bench_table_keyed_by_method(tmp_path):
    ours = [_summary(tmp_path, f"ours{i}", k) for i, k in enumerate((41, 39))]
    dp = _summary(tmp_path, "dp", 25, method="dp")
    out = tmp_path / "t.json"
    main([f"ours, whitened={ours[0]},{ours[1]}", f"DP (no touch)={dp}", "--out", str(tmp_path / "r.png"), "--json", str(out)])
    rows = json.loads(out.read_text())["table_I"]
    assert [(r["label"], r["reads"], r["successes"], r["n"]) for r in rows] == [
        ("ours", "ours, whitened", 80, 100), ("dp", "DP (no touch)", 25, 50)]
    assert len(rows[0]["runs"]) == 2 and rows[1]["ci95"][0] < 0.5 < rows[1]["ci95"][1]


def test_a_row_pooling_two_methods_is_refused(tmp_path):
    a, b = _summary(tmp_path, "ours", 41), _summary(tmp_path, "dp", 25, method="dp")
    with pytest.raises(ValueError, match="different methods"):
        read_row(f"x={a},{b}")
