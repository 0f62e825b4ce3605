"""The closed-loop evaluation's configuration, rows, scenes and tables (no ROS, no graph)."""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from sil_tools import episode_eval as ee

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("eval_closed_loop",
                                               REPO / "scripts" / "eval_closed_loop.py")
E = sys.modules["eval_closed_loop"] = importlib.util.module_from_spec(_spec)  # dataclasses need it
_spec.loader.exec_module(E)
SCEN = REPO / "scenarios"


def test_predictor_parameters_the_rows_set_exist():
    # A misspelt or renamed name would only fail inside an episode, as a launcher error.
    from dataclasses import fields

    from symbol_predictor.masking import MaskConfig
    from symbol_predictor.postprocess import FlickerConfig
    known = {f"{prefix}.{f.name}" for prefix, cls in (("mask", MaskConfig),
                                                      ("flicker", FlickerConfig))
             for f in fields(cls)}
    rows = E.build_rows(E.EvalConfig(tasks=("C",)), E.SUITES, Path("m"), SCEN)
    given = {a.split(".", 1)[1].split(":=")[0] for r in rows for a in r.args
             if a.startswith("symbol_predictor.")}
    assert "mask.mask_all_done" in given and "flicker.min_len" in given
    assert given <= known, given - known


@pytest.mark.parametrize("kw, field", [({"runs": 0}, "runs"), ({"jobs": 9}, "jobs"),
                                       ({"tasks": ("BLOCKS",)}, "tasks"), ({"rtf": 0.0}, "rtf"),
                                       ({"domain_base": 240}, "domain_base")])
def test_config_rejects_bad_values(kw, field):
    with pytest.raises(ValueError, match=f"EvalConfig.{field}"):
        E.EvalConfig(**kw)
    with pytest.raises(ValueError, match="unknown symbol"):
        E.EvalConfig(wrong_symbol="Z")


def test_rows_of_each_suite(tmp_path):
    cfg = E.EvalConfig(tasks=("C", "ABC"), time_scale=0.5)
    rows = E.build_rows(cfg, E.SUITES, tmp_path / "m", SCEN)
    by = {}
    for r in rows:
        by.setdefault(r.suite, []).append(r)
    assert [(r.name, r.task, r.limit) for r in by["main"]] == [("seq2seq_sl20", "C", 30.0),
                                                               ("seq2seq_sl20", "ABC", 60.0)]
    assert len(by["ablation"]) == 21 * 2 + 2 and len(by["multi"]) == 2 and len(by["wrong"]) == 2
    strict = next(r for r in by["ablation"] if r.name == "no_retry_failed")
    assert strict.args == ("-p", "action_queue.retry_failed:=false")
    unmasked = next(r for r in by["ablation"] if r.name == "no_mask_completed")
    assert unmasked.args == ("-p", "symbol_predictor.mask.mask_completed:=false")
    old = next(r for r in by["ablation"] if r.name == "no_grammar_recovery_idle_rules")
    assert old.args == ("-p", "symbol_predictor.mask.approach_grammar:=false",
                        "-p", "symbol_predictor.mask.approach_first:=false",
                        "-p", "symbol_predictor.mask.mask_dead_approach:=false",
                        "-p", "symbol_predictor.mask.no_done_after_recovery:=false",
                        "-p", "symbol_predictor.mask.idle_no_action_s:=0.0",
                        "-p", "action_queue.drop_done_pending:=false",
                        "-p", "action_queue.home_after_failures:=0",
                        "-p", "action_queue.requeue_standing:=0")
    for name, arg in (("no_idle_no_action_mask", "symbol_predictor.mask.idle_no_action_s:=0.0"),
                      ("no_requeue_standing", "action_queue.requeue_standing:=0")):
        assert next(r for r in by["ablation"] if r.name == name).args == ("-p", arg)
    idle = next(r for r in by["ablation"] if r.name == "blocks_no_idle_no_action_mask")
    assert idle.task == "BLOCKS" and "symbol_predictor.mask.idle_no_action_s:=0.0" in idle.args
    assert {r.name for r in by["perturb"]} == {p.stem for p in SCEN.glob("*.yaml")}
    assert by["blocks"][0].embedding.endswith("embedding_blocks.pt")
    tcn = next(r for r in by["ablation"] if r.name == "tcn_sl20" and r.task == "ABC")
    assert tcn.predictor == str(tmp_path / "m" / "ABC" / "tcn_sl20.pt")
    joints = next(r for r in by["ablation"] if r.name == "seq2seq_joints_sl20" and r.task == "C")
    assert joints.predictor == str(tmp_path / "m" / "C" / "seq2seq_joints_sl20.pt")
    flick = next(r for r in by["ablation"] if r.name == "with_flicker_filter")
    assert "symbol_predictor.flicker.min_len:=3" in flick.args
    wrong = by["wrong"][0]
    assert wrong.forced == "J" and wrong.args == ("--force", "J")
    c = {"task": "C", "door": "open", "objects": {"cup": {"region": "front"},
                                                  "ball": {"region": "front"}}}
    full = {"task": "ABCDEF", "door": "closed", "objects": {"cup": {"region": "inside"},
                                                            "ball": {"region": "inside"}}}
    assert (E.mid_plan(c), E.mid_plan(full)) == (1, 6)    # H | C;  I E G A H B | H C G D J F
    assert wrong.limit == 30.0 * 1.5
    assert all(r.missing() for r in rows)       # no models in tmp_path
    with pytest.raises(ValueError, match="unknown suite 'nope'"):
        E.build_rows(cfg, ["nope"], tmp_path, SCEN)
    with pytest.raises(ValueError, match="no perturbation scenarios"):
        E.build_rows(cfg, ["perturb"], tmp_path, tmp_path)


def test_the_default_evaluation_is_main_and_perturb_with_fewer_perturbed_runs(tmp_path):
    a, cfg, rows = E.parse(["--runs", "3", "--perturb-runs", "2"])
    assert {r.suite for r in rows} == {"main", "perturb"} and cfg.perturb_runs == 2
    jobs = E.plan_jobs(cfg, rows, tmp_path)
    n_pert = len(list(SCEN.glob("*.yaml")))
    assert len(jobs) == 3 * 4 + 2 * n_pert
    assert [j.index for j in jobs if j.row.suite == "perturb"] == sorted([0, 1] * n_pert)
    assert E.parse([])[1].perturb_runs == 5
    with pytest.raises(ValueError, match="EvalConfig.perturb_runs"):
        E.EvalConfig(perturb_runs=0)


def test_scenes_are_seeded_and_perturbations_really_move_things():
    cfg = E.EvalConfig()
    main = E.build_rows(cfg, ["main"], REPO / "models", SCEN)[3]        # ABCDEF
    assert E.scene_for(main, 1000) == E.scene_for(main, 1000) != E.scene_for(main, 1001)
    for row in E.build_rows(cfg, ["perturb"], REPO / "models", SCEN):
        for seed in range(1000, 1025):
            d = E.scene_for(row, seed)
            assert d["task"] == row.task and len(d["events"]) == 1
            ev = d["events"][0]
            if "move" in ev:
                start, to = d["objects"][ev["move"]], ev["to"]
                assert start["region"] != to["region"] or np.hypot(
                    to["x"] - start["x"], to["y"] - start["y"]) >= E.MIN_MOVE


def test_bad_template_is_rejected(tmp_path):
    (tmp_path / "bad.yaml").write_text("task: C\nobjects: {cup: {region: front}}\n")
    with pytest.raises(ValueError, match="needs a task and at least one event"):
        E.load_template(tmp_path / "bad.yaml")
    (tmp_path / "bad2.yaml").write_text("task: C\nevents: [{at: 1.0, move: sofa, to: {region: "
                                        "front}}]\nobjects: {cup: {region: front}, ball: "
                                        "{region: front}}\n")
    with pytest.raises(ValueError, match="sofa"):
        E.load_template(tmp_path / "bad2.yaml")


def rec(suite, row, task, outcome, i=0, **kw):
    return {"key": f"{suite}/{row}/{task}/{i:03d}", "suite": suite, "row": row, "task": task,
            "index": i, "outcome": outcome, "events": kw.pop("events", []),
            "recovery_s": kw.pop("recovery_s", None), "cpu_s": 40.0, "run_dir": "x",
            **{"status": "ok", **kw}}


def test_tables_count_honestly(tmp_path):
    recs = [rec("main", "seq2seq_sl20", "C", o, i) for i, o in
            enumerate(["success", "success", "recovered", "failure"])]
    recs += [rec("perturb", "ball_back", "ABCDEF", "success", 0, events=[{"t": 5.0}],
                 recovery_s=12.0),
             rec("perturb", "ball_back", "ABCDEF", "failure", 1, events=[{"t": 5.0}]),
             rec("perturb", "ball_back", "ABCDEF", "success", 2)]          # event never fired
    recs += [rec("wrong", "forced_J", "C", "recovered", 0, forced_at=3.0),
             rec("wrong", "forced_J", "C", "success", 1, status="unforced")]
    recs += [{"key": "main/seq2seq_sl20/ABC/000", "suite": "main", "row": "seq2seq_sl20",
              "task": "ABC", "index": 0, "status": "error", "run_dir": "y"}]
    J = E.write_tables(recs, tmp_path, E.EvalConfig(), {"multi/x/C": ["models/MULTI/x.pt"]})
    assert J["main"]["C"] == {"success": 2, "recovered": 1, "failure": 1, "n": 4,
                              "goal_rate": 0.75, "paper": {"success": 17, "recovered": 1,
                                                           "failure": 2, "goal_rate": 0.9}}
    assert J["main"]["ABC"]["n"] == 0 and J["errors"] == 1
    p = J["perturb"]["ball_back"]
    assert (p["runs"], p["fired"], p["goal"], p["goal_rate"], p["recovery_s_median"]) == (
        3, 2, 1, 0.5, 12.0)
    assert J["wrong"]["forced_J/C"]["n"] == 1
    md = (tmp_path / "table2.md").read_text()
    assert "| Manipulation C | 2 | 1 | 1 | 75.0% | 4 | 17/1/2 | 90.0% |" in md
    assert "main/seq2seq_sl20/ABC/000: the episode did not finish" in md
    assert "multi/x/C: not run, missing models/MULTI/x.pt" in md
    assert "wrong/forced_J/C/001: the wrong symbol was never forced" in md
    assert json.loads((tmp_path / "table2.json").read_text())["perturb"]["ball_back"]["fired"] == 2
    paths = E.write_bars(recs, tmp_path)
    assert {p.name for p in paths} == {"bars_C.png", "perturbations.png"}
    assert ee.tally([]).n == 0


def test_domain_ids_are_claimed_once_per_host():
    mine, other = [], []
    a = E.claim_domains(225, 2, mine)
    b = E.claim_domains(225, 2, other)
    assert len(set(a) | set(b)) == 4
    with pytest.raises(ValueError, match="no 9 free ROS domain ids"):
        E.claim_domains(225, 9, [])
    for f in mine + other:
        f.close()
    assert E.claim_domains(225, 1, mine) == [min(a + b)]


def test_the_graph_controller_knows_the_cabinet_opening():
    # Unset, every "enter" phase is skipped and reaches into the cabinet stall against its walls.
    import yaml
    from sim_bridge import assets
    params = yaml.safe_load((REPO / "config" / "dsp_controller.yaml").read_text())
    assert params["dsp_controller"]["ros__parameters"]["controller.cabinet_front_x"] == \
        pytest.approx(assets.CAB_FRONT)
