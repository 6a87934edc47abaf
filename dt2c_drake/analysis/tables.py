"""The results tables of README.md and docs/*.md, made from committed ``results.json`` files.

A Markdown file marks each generated table with a pair of comments, each a line of its own::

    <!-- results:dynamic_projected -->
    | Strategy | ... |
    <!-- /results:dynamic_projected -->

``docs/results/results.yaml`` (:class:`TablesManifest`) says, per block name, which table
kind fills it, from which results (``docs/results/NAME/results.json``, the file
``dt2c benchmark`` writes, copied as it is) and in which files; and, per result, the command
that wrote it. ``dt2c tables`` rewrites the blocks (``--check``: names the stale ones), and
``tests/test_tables.py`` fails when a committed block differs from what it would write, so
that no number in a table is typed by hand. The tables are those of
:mod:`dt2c_drake.analysis.report`.
"""

import dataclasses
import json
import re
import shlex
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dt2c_drake.analysis.report import comparison_table, markdown_table, settling_markdown_table
from dt2c_drake.config import ConfigError, load_typed

REPO_ROOT = Path(__file__).resolve().parents[2]
RESULTS_DIR = Path("docs") / "results"  # relative to the repository's root
MANIFEST = RESULTS_DIR / "results.yaml"

# A block's table kind -> what fills it: Table IV (RMSE to the settling time), the whole-run
# RMSE in Table IV's layout, the settling times, or `dt2c compare`'s table of labelled results.
KINDS = ("table_iv", "whole_run", "settling_times", "comparison")

# A marker is a line of its own (a mention inside a sentence or `code` is not one).
_MARKER = re.compile(r"^<!-- *(/?)results:([A-Za-z0-9_.-]+) *-->[ \t]*$", re.MULTILINE)


@dataclasses.dataclass
class ResultRecord:
    """One committed ``results.json`` (``docs/results/NAME/results.json``)."""

    command: str = ""  # the `dt2c benchmark ...` that wrote it (its --out: the copy's source)


@dataclasses.dataclass
class BlockSource:
    """A result a block is made from; ``label``: its rows' label in a comparison (default:
    the result's name)."""

    result: str = ""
    label: str = ""


@dataclasses.dataclass
class TableBlock:
    """What fills the block between ``<!-- results:NAME -->`` and ``<!-- /results:NAME -->``."""

    kind: str = dataclasses.field(default="", metadata={"choices": KINDS})
    files: list[str] = dataclasses.field(default_factory=list)  # relative to the root
    results: list[BlockSource] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class TablesManifest:
    """``docs/results/results.yaml``: the committed results and the blocks made from them."""

    results: dict[str, ResultRecord] = dataclasses.field(default_factory=dict)
    blocks: dict[str, TableBlock] = dataclasses.field(default_factory=dict)

    def validate(self, source: str) -> None:
        """The checks types cannot express: a kind per block, one result per Table IV-like
        block, known result names, distinct labels, a ``dt2c benchmark`` command per result."""
        for name, record in self.results.items():
            try:
                words = shlex.split(record.command)
            except ValueError as exc:  # an unbalanced quote
                raise ConfigError(f"{source}: key 'results.{name}.command': {exc}") from exc
            if words[:2] != ["dt2c", "benchmark"] or len(words) < 3:
                raise ConfigError(f"{source}: key 'results.{name}.command': expected "
                                  f"'dt2c benchmark SCENARIO ...', got {record.command!r}")
        for name, block in self.blocks.items():
            key = f"blocks.{name}"
            if not _MARKER.fullmatch(f"<!-- results:{name} -->"):
                raise ConfigError(f"{source}: key '{key}': a block name is letters, digits, "
                                  "'_', '.' and '-'")
            if not block.kind:
                raise ConfigError(f"{source}: key '{key}.kind': missing (one of {list(KINDS)})")
            if not block.files:
                raise ConfigError(f"{source}: key '{key}.files': no file to fill")
            if not block.results:
                raise ConfigError(f"{source}: key '{key}.results': no result to make it from")
            if block.kind != "comparison" and len(block.results) != 1:
                raise ConfigError(f"{source}: key '{key}.results': a {block.kind} block is made "
                                  f"from one result, got {len(block.results)}")
            labels = [s.label or s.result for s in block.results]
            for i, item in enumerate(block.results):
                if item.result not in self.results:
                    raise ConfigError(
                        f"{source}: key '{key}.results[{i}].result': no result "
                        f"{item.result!r} (known: {', '.join(self.results) or 'none'})")
                if labels.index(labels[i]) != i:
                    raise ConfigError(f"{source}: key '{key}.results[{i}]': label "
                                      f"{labels[i]!r} twice")


@dataclasses.dataclass
class FileUpdate:
    """One Markdown file's text and the text with its blocks regenerated."""

    path: Path
    old: str
    new: str
    blocks: list[str]  # the file's marked blocks, in order
    stale: list[str]  # those whose table changes


def display_path(path: Path) -> str:
    """``path`` relative to the working directory where it is inside it (shorter messages)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _line(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def _spans(text: str, source: str) -> dict[str, tuple[int, int, int]]:
    """{block name: (start of its content, end of its content, line of its opening marker)};
    a ConfigError naming ``source``, the line and the marker for an unpaired, nested or
    repeated marker."""
    spans: dict[str, tuple[int, int, int]] = {}
    open_name, open_end, open_line = None, 0, 0
    for match in _MARKER.finditer(text):
        closing, name = match.group(1) == "/", match.group(2)
        line = _line(text, match.start())
        if not closing:
            if open_name is not None:
                raise ConfigError(f"{source}:{open_line}: <!-- results:{open_name} --> has no "
                                  f"closing <!-- /results:{open_name} --> before line {line}")
            if name in spans:
                raise ConfigError(f"{source}:{line}: block '{name}' is marked twice (first at "
                                  f"line {spans[name][2]})")
            open_name, open_end, open_line = name, match.end(), line
        elif open_name != name:
            raise ConfigError(f"{source}:{line}: <!-- /results:{name} --> closes no "
                              f"<!-- results:{name} -->")
        else:
            spans[name] = (open_end, match.start(), open_line)
            open_name = None
    if open_name is not None:
        raise ConfigError(f"{source}:{open_line}: <!-- results:{open_name} --> has no closing "
                          f"<!-- /results:{open_name} -->")
    return spans


def marked_blocks(text: str, source: str = "<text>") -> dict[str, str]:
    """The marked blocks of a Markdown text: {name: the text between its markers}."""
    return {name: text[start:end] for name, (start, end, _) in _spans(text, source).items()}


def fill_blocks(text: str, blocks: Mapping[str, str], source: str = "<text>") -> str:
    """``text`` with the content of each marked block replaced by ``blocks[name]`` (a table
    ending in a newline, placed on the line after the opening marker); the rest is kept byte
    for byte. A marked block without a table, a table without its block, or a bad marker is a
    ConfigError naming ``source``."""
    spans = _spans(text, source)
    for name, (_, _, line) in spans.items():
        if name not in blocks:
            raise ConfigError(f"{source}:{line}: block '{name}' has no table")
    missing = [name for name in blocks if name not in spans]
    if missing:
        raise ConfigError(f"{source}: no <!-- results:{missing[0]} --> marker")
    out, pos = [], 0
    for name, (start, end, _) in sorted(spans.items(), key=lambda kv: kv[1][0]):
        out += [text[pos:start], "\n", blocks[name]]
        pos = end
    out.append(text[pos:])
    return "".join(out)


def strategy_entries(results: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """A ``results.json``'s per-strategy entries (without ``complete`` and ``overrides``)."""
    return {k: v for k, v in results.items() if isinstance(v, Mapping) and "runs" in v}


def block_table(block: TableBlock, results: Mapping[str, Mapping[str, Any]]) -> str:
    """The Markdown table of ``block`` from ``results`` (result name -> its results.json)."""
    if block.kind == "comparison":
        return comparison_table({s.label or s.result: results[s.result] for s in block.results})
    entries = strategy_entries(results[block.results[0].result])
    if block.kind == "settling_times":
        return settling_markdown_table(entries)
    return markdown_table(entries, "settling" if block.kind == "table_iv" else "whole_run")


def load_manifest(root: Path = REPO_ROOT) -> TablesManifest:
    """``root``'s ``docs/results/results.yaml``, checked (ConfigError naming the key)."""
    return load_typed(TablesManifest, root / MANIFEST)


def _command_options(command: str, option: str) -> list[str]:
    """The values of ``option`` in a command line, in order (``--opt V`` and ``--opt=V``)."""
    words, values = shlex.split(command), []
    for i, word in enumerate(words):
        if word == option and i + 1 < len(words):
            values.append(words[i + 1])
        elif word.startswith(option + "="):
            values.append(word[len(option) + 1:])
    return values


def load_results(manifest: TablesManifest, root: Path = REPO_ROOT) -> dict[str, dict]:
    """Each result's ``docs/results/NAME/results.json`` (name -> content), checked against
    its command: a complete benchmark, the command's ``--set`` as its ``overrides`` and, if
    given, ``--runs`` runs per strategy. A missing, unreadable or mismatched file is a
    ConfigError naming it and the manifest's key."""
    manifest_name = display_path(root / MANIFEST)
    loaded = {}
    for name, record in manifest.results.items():
        path = root / RESULTS_DIR / name / "results.json"
        where = f"{display_path(path)} (key 'results.{name}' of {manifest_name})"
        try:
            results = json.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{where}: no such file; copy it from the --out folder of "
                              f"`{record.command}`") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{where}: not a readable results.json ({exc})") from exc
        if not isinstance(results, dict) or not strategy_entries(results):
            raise ConfigError(f"{where}: no strategy's results in it")
        if results.get("complete") is not True:
            raise ConfigError(f"{where}: the benchmark was interrupted (complete: "
                              f"{results.get('complete')!r})")
        sets = _command_options(record.command, "--set")
        if results.get("overrides", []) != sets:
            raise ConfigError(f"{where}: its overrides {results.get('overrides')} are not the "
                              f"command's --set {sets}")
        for runs in _command_options(record.command, "--runs")[-1:]:
            counts = {s: e["runs"] for s, e in strategy_entries(results).items()}
            if any(str(n) != runs for n in counts.values()):
                raise ConfigError(f"{where}: runs per strategy {counts}, the command's --runs "
                                  f"{runs}")
        loaded[name] = results
    return loaded


def markdown_files(root: Path, manifest: TablesManifest) -> list[Path]:
    """The files whose blocks are regenerated: README.md and docs/*.md (those there), and
    every file the manifest names."""
    paths = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    paths = [p for p in paths if p.is_file()]
    for block in manifest.blocks.values():
        paths += [root / f for f in block.files if root / f not in paths]
    return paths


def regenerate(root: Path = REPO_ROOT) -> list[FileUpdate]:
    """Every marked file under ``root`` with its blocks regenerated from the committed
    results (nothing is written). A marker no block of the manifest fills, or a block
    missing from a file the manifest names for it, is a ConfigError naming both."""
    root = Path(root).resolve()
    manifest = load_manifest(root)
    manifest_name = display_path(root / MANIFEST)
    results = load_results(manifest, root)
    tables = {name: block_table(block, results) for name, block in manifest.blocks.items()}
    updates = []
    for path in markdown_files(root, manifest):
        relative = path.relative_to(root).as_posix()
        source = display_path(path)
        if not path.is_file():
            block = next(n for n, b in manifest.blocks.items() if relative in b.files)
            raise ConfigError(f"{manifest_name}: key 'blocks.{block}.files': no such file "
                              f"{source}")
        text = path.read_text()
        spans = _spans(text, source)
        for name, (_, _, line) in spans.items():
            if name not in manifest.blocks:
                raise ConfigError(f"{source}:{line}: block '{name}' is not in {manifest_name}")
            if relative not in manifest.blocks[name].files:
                raise ConfigError(f"{source}:{line}: block '{name}' is not in its "
                                  f"'blocks.{name}.files' of {manifest_name}")
        wanted = [n for n, b in manifest.blocks.items() if relative in b.files]
        for name in wanted:
            if name not in spans:
                raise ConfigError(f"{manifest_name}: key 'blocks.{name}.files': {source} has "
                                  f"no <!-- results:{name} --> marker")
        if not spans:
            continue
        current = marked_blocks(text, source)
        blocks = {name: tables[name] for name in spans}
        new = fill_blocks(text, blocks, source)
        stale = [name for name in spans if current[name] != "\n" + tables[name]]
        updates.append(FileUpdate(path=path, old=text, new=new, blocks=list(spans),
                                  stale=stale))
    return updates
