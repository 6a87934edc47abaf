"""The generated results tables (``dt2c tables``): the committed blocks of README.md and
docs/*.md match their committed results.json; block replacement on plain strings; a bad
manifest, a missing results.json or an unpaired marker is one line naming file and key."""

import json
import shutil
from pathlib import Path

import pytest

from dt2c_drake.analysis.tables import (
    MANIFEST,
    REPO_ROOT,
    RESULTS_DIR,
    block_table,
    fill_blocks,
    load_manifest,
    load_results,
    marked_blocks,
    regenerate,
    strategy_entries,
)
from dt2c_drake.cli import main as dt2c
from dt2c_drake.commands.benchmark import ALL_STRATEGIES
from dt2c_drake.config import ConfigError

DOC = """# Title

Some text.

<!-- results:first -->
| old | table |
<!-- /results:first -->

Between, kept.
<!-- results:second -->
<!-- /results:second -->
The end, without a newline."""


# --- the committed tables ---------------------------------------------------------------

def test_committed_blocks_match_their_results():
    stale = [f"{u.path.relative_to(REPO_ROOT)}: {name}" for u in regenerate() for name in u.stale]
    assert not stale, f"stale results blocks {stale}: run `dt2c tables`"


def test_the_manifest_covers_readme_and_the_comparison():
    blocks = {u.path.relative_to(REPO_ROOT).as_posix(): u.blocks for u in regenerate()}
    assert blocks["README.md"] == ["dynamic_projected", "static_projected", "dynamic_rendered",
                                   "static_rendered"]
    assert blocks["docs/comparison.md"] == ["comparison_dynamic", "comparison_static"]


def test_readme_blocks_hold_their_tables():
    manifest = load_manifest()
    results = load_results(manifest)
    readme = marked_blocks((REPO_ROOT / "README.md").read_text())
    for name, content in readme.items():
        assert content == "\n" + block_table(manifest.blocks[name], results)


def test_headline_results_are_what_their_blocks_say():
    """The README's four Table IVs: 5 runs of every strategy, the defaults (no --set), a
    complete benchmark; the camera and scenario as the command says."""
    manifest = load_manifest()
    for name, scenario, camera in [("dynamic_projected", "dynamic_target", "--camera projected"),
                                   ("static_projected", "static_target", "--camera projected"),
                                   ("dynamic_rendered", "dynamic_target", None),
                                   ("static_rendered", "static_target", None)]:
        results = json.loads((REPO_ROOT / RESULTS_DIR / name / "results.json").read_text())
        assert results["complete"] is True and results["overrides"] == []
        assert [k for k in results if k not in ("complete", "overrides")] == list(
            ALL_STRATEGIES)
        assert {results[s]["runs"] for s in ALL_STRATEGIES} == {5}
        command = manifest.results[name].command
        assert command.startswith(f"dt2c benchmark {scenario} ")
        assert ("--camera" in command) == (camera is not None)
        if camera:
            assert camera in command


# --- fill_blocks and marked_blocks on plain strings --------------------------------------

def test_fill_blocks_replaces_only_the_blocks_content():
    new = fill_blocks(DOC, {"first": "| a | b |\n", "second": "| c |\n"})
    assert new == DOC.replace("| old | table |\n", "| a | b |\n").replace(
        "<!-- results:second -->\n", "<!-- results:second -->\n| c |\n")
    assert marked_blocks(new) == {"first": "\n| a | b |\n", "second": "\n| c |\n"}
    assert fill_blocks(new, {"first": "| a | b |\n", "second": "| c |\n"}) == new


def test_text_without_markers_is_unchanged():
    assert fill_blocks("no blocks\n", {}) == "no blocks\n"
    assert marked_blocks("no blocks\n") == {}


def test_a_marker_is_a_line_of_its_own():
    text = "Blocks sit between `<!-- results:NAME -->` and\n  <!-- /results:NAME -->\n"
    assert marked_blocks(text) == {}
    assert fill_blocks(text, {}) == text


@pytest.mark.parametrize(("text", "message"), [
    ("a\n<!-- results:x -->\n| t |\n", r"^doc.md:2: <!-- results:x --> has no closing"),
    ("<!-- results:x -->\n<!-- results:y -->\n<!-- /results:y -->\n",
     r"^doc.md:1: <!-- results:x --> has no closing <!-- /results:x --> before line 2"),
    ("a\n\n<!-- /results:x -->\n", r"^doc.md:3: <!-- /results:x --> closes no"),
    ("<!-- results:x -->\n<!-- /results:y -->\n", r"^doc.md:2: <!-- /results:y --> closes no"),
    ("<!-- results:x -->\n<!-- /results:x -->\n<!-- results:x -->\n<!-- /results:x -->\n",
     r"^doc.md:3: block 'x' is marked twice \(first at line 1\)"),
])
def test_bad_markers_name_the_file_and_line(text, message):
    with pytest.raises(ConfigError, match=message):
        marked_blocks(text, "doc.md")
    with pytest.raises(ConfigError, match=message):
        fill_blocks(text, {"x": "", "y": ""}, "doc.md")


def test_a_block_without_a_table_and_a_table_without_a_block_are_named():
    with pytest.raises(ConfigError, match=r"^doc.md:5: block 'first' has no table"):
        fill_blocks(DOC, {"second": ""}, "doc.md")
    with pytest.raises(ConfigError, match=r"^doc.md: no <!-- results:third --> marker"):
        fill_blocks(DOC, {"first": "", "second": "", "third": ""}, "doc.md")


# --- the manifest and the command, on a small copy ---------------------------------------

MANIFEST_TEXT = """
results:
  dyn:
    command: dt2c benchmark dynamic_target --runs 5 --camera projected --out out/x
  dyn_slack:
    command: >-
      dt2c benchmark dynamic_target --runs 5 --camera projected
      --set whole_body.reference_scaling=slack_box --out out/y
blocks:
  table:
    kind: table_iv
    files: [README.md]
    results: [{result: dyn}]
  whole:
    kind: whole_run
    files: [docs/page.md]
    results: [{result: dyn}]
  settling:
    kind: settling_times
    files: [docs/page.md]
    results: [{result: dyn}]
  ab:
    kind: comparison
    files: [docs/page.md]
    results: [{label: defaults, result: dyn}, {result: dyn_slack}]
"""


def _block(name: str) -> str:
    return f"<!-- results:{name} -->\n| stale |\n<!-- /results:{name} -->\n"


@pytest.fixture
def root(tmp_path: Path) -> Path:
    """A repository root with a README, a docs page, two results and the manifest."""
    for name, source in [("dyn", "dynamic_projected"), ("dyn_slack", "dynamic_slack_box")]:
        (tmp_path / RESULTS_DIR / name).mkdir(parents=True)
        shutil.copy(REPO_ROOT / RESULTS_DIR / source / "results.json",
                    tmp_path / RESULTS_DIR / name / "results.json")
    (tmp_path / MANIFEST).write_text(MANIFEST_TEXT)
    (tmp_path / "README.md").write_text(f"# R\n\n{_block('table')}\nend\n")
    (tmp_path / "docs" / "page.md").write_text(
        f"{_block('whole')}\n{_block('settling')}\ntext\n{_block('ab')}")
    (tmp_path / "docs" / "other.md").write_text("no blocks\n")
    return tmp_path


def test_each_kind_fills_its_block(root):
    (update,) = [u for u in regenerate(root) if u.path.name == "page.md"]
    blocks = marked_blocks(update.new)
    dyn = json.loads((root / RESULTS_DIR / "dyn" / "results.json").read_text())
    hmc = dyn["apvs+hmc"]["position_m"]
    assert f"| APVS + HMC | 5/5 | {hmc['whole_run_mean']:.3f} |" in blocks["whole"]
    assert blocks["settling"].splitlines()[1].startswith("| Strategy | Settling time")
    assert f"| {hmc['settling_time_s']:.3f} |" in blocks["settling"]
    labels = [row.split("|")[1].strip() for row in blocks["ab"].splitlines()[3:]]
    dyn_slack = json.loads((root / RESULTS_DIR / "dyn_slack" / "results.json").read_text())
    assert labels == ["defaults"] * len(strategy_entries(dyn)) + ["dyn_slack"] * len(
        strategy_entries(dyn_slack))


def test_tables_check_names_the_stale_blocks_and_writes_nothing(root, capsys):
    before = (root / "README.md").read_text()
    assert dt2c(["tables", "--check", "--root", str(root)]) == 1
    out = capsys.readouterr().out
    for name in ("table", "whole", "settling", "ab"):
        assert f"block '{name}' is stale" in out
    assert (root / "README.md").read_text() == before


def test_tables_writes_the_blocks_then_check_passes(root, capsys):
    assert dt2c(["tables", "--root", str(root)]) == 0
    readme = (root / "README.md").read_text()
    assert readme.startswith("# R\n\n<!-- results:table -->\n| Strategy | Success Rate |")
    assert readme.endswith("<!-- /results:table -->\n\nend\n")
    assert (root / "docs" / "other.md").read_text() == "no blocks\n"
    capsys.readouterr()
    assert dt2c(["tables", "--check", "--root", str(root)]) == 0
    assert "up to date" in capsys.readouterr().out


@pytest.mark.parametrize(("change", "message"), [
    (("results:", "results:\n  x: {colour: red}"),
     r"results\.yaml: unknown key 'results\.x\.colour'"),
    (("kind: whole_run", "kind: whole"),
     r"results\.yaml: key 'blocks\.whole\.kind': expected one of"),
    (("    kind: whole_run\n", ""), r"results\.yaml: key 'blocks\.whole\.kind': missing"),
    (("  whole:\n", "  whole:\n kind: x\n"), r"results\.yaml: not valid YAML \(.*line"),
    (("{result: dyn_slack}", "{result: dyn_slak}"),
     r"results\.yaml: key 'blocks\.ab\.results\[1\]\.result': no result 'dyn_slak'"),
    (("results: [{result: dyn}]\n  whole", "results: [{result: dyn}, {result: dyn}]\n  whole"),
     r"results\.yaml: key 'blocks\.table\.results': a table_iv block is made from one"),
    (("{label: defaults, result: dyn}", "{label: dyn_slack, result: dyn}"),
     r"results\.yaml: key 'blocks\.ab\.results\[1\]': label 'dyn_slack' twice"),
    (("dt2c benchmark dynamic_target --runs", "dt2c run dynamic_target --runs"),
     r"results\.yaml: key 'results\.dyn\.command': expected 'dt2c benchmark"),
    (("files: [README.md]", "files: [README.md, NOTES.md]"),
     r"results\.yaml: key 'blocks\.table\.files': no such file .*NOTES\.md"),
    (("--set whole_body.reference_scaling=slack_box", "--set loss_policy=hold_fov"),
     r"dyn_slack/results\.json \(key 'results\.dyn_slack' of .*results\.yaml\): its overrides "
     r"\['whole_body\.reference_scaling=slack_box'\] are not the command's --set "
     r"\['loss_policy=hold_fov'\]"),
    (("--runs 5 --camera projected --out", "--runs 3 --camera projected --out"),
     r"dyn/results\.json \(key 'results\.dyn' of .*\): runs per strategy .* --runs 3"),
])
def test_a_bad_manifest_is_one_line_naming_file_and_key(root, capsys, change, message):
    text = (root / MANIFEST).read_text()
    assert change[0] in text
    (root / MANIFEST).write_text(text.replace(change[0], change[1], 1))
    with pytest.raises(ConfigError, match=message):
        regenerate(root)
    assert dt2c(["tables", "--check", "--root", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dt2c tables: error: ") and err.count("\n") == 1


def test_a_missing_results_json_names_it_and_its_command(root):
    (root / RESULTS_DIR / "dyn_slack" / "results.json").unlink()
    with pytest.raises(ConfigError, match=r"dyn_slack/results\.json \(key 'results\.dyn_slack' "
                       r"of .*\): no such file; copy it from the --out folder of `dt2c bench"):
        regenerate(root)


def test_an_interrupted_benchmark_is_refused(root):
    path = root / RESULTS_DIR / "dyn" / "results.json"
    path.write_text(path.read_text().replace('"complete": true', '"complete": false'))
    with pytest.raises(ConfigError, match=r"dyn/results\.json .*: the benchmark was interrupted"):
        regenerate(root)


def test_markers_the_manifest_does_not_know_or_unpaired_are_named(root):
    page = root / "docs" / "other.md"
    page.write_text("a\n<!-- results:nameless -->\n<!-- /results:nameless -->\n")
    with pytest.raises(ConfigError, match=r"other\.md:2: block 'nameless' is not in .*results"):
        regenerate(root)
    page.write_text("a\n<!-- results:table -->\n")
    with pytest.raises(ConfigError, match=r"other\.md:2: <!-- results:table --> has no closing"):
        regenerate(root)
    page.write_text("fine\n")
    (root / "README.md").write_text(f"# R\n\n{_block('table')}\n{_block('whole')}")
    with pytest.raises(ConfigError, match=r"README\.md:7: block 'whole' is not in its "
                       r"'blocks\.whole\.files' of .*results\.yaml"):
        regenerate(root)
    (root / "README.md").write_text("# R, the block removed\n")
    with pytest.raises(ConfigError, match=r"results\.yaml: key 'blocks\.table\.files': .*README"
                       r"\.md has no <!-- results:table --> marker"):
        regenerate(root)
