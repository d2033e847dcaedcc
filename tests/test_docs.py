"""The docs say what the code does: the README's example runs and its numbers are on the pages it
links to, every public name is in the API reference, the pose-file recipes read a real file, and
the command line reports its version. (The site itself is built strictly by `make docs`.)"""
import ast
import csv
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

import holopose as hp

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"


def _readme() -> str:
    return README.read_text(encoding="utf-8")


def test_readme_is_short():
    assert len(_readme().splitlines()) <= 250


def test_readme_links_point_at_files_that_exist():
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", _readme()):
        if target.startswith("http"):
            continue
        assert (ROOT / target).exists(), f"README links to {target}, which does not exist"


def _headline_rows() -> list[tuple[str, Path]]:
    text = _readme()
    section = text.split("## Headline results", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or cells[0] in ("", "---"):
            continue
        link = re.search(r"\]\(([^)#]+)", cells[2])
        if link:
            rows.append((cells[1], ROOT / link.group(1)))
    return rows


def _numbers(text: str) -> set[str]:
    # "3.0-3.3" is two numbers; "1,791" is one; single digits ("7 x 7") are words.
    found = re.findall(r"\d[\d,]*\.?\d*", text)
    return {n.rstrip(".,") for n in found if "." in n or "," in n or len(n) >= 2}


def test_every_headline_number_is_on_the_page_it_links_to():
    rows = _headline_rows()
    assert len(rows) >= 5, "the README's headline table was not found"
    for result, page in rows:
        body = page.read_text(encoding="utf-8")
        for number in _numbers(result):
            token = rf"(?<![\d.,]){re.escape(number)}(?![\d]|[.,]\d)"
            assert re.search(token, body), (f"README's {number!r} ({result!r}) is not on "
                                            f"{page.name}")


def _readme_python_block() -> str:
    blocks = re.findall(r"```python\n(.*?)```", _readme(), flags=re.S)
    assert blocks, "the README has no Python example"
    return blocks[0]


def test_the_readme_example_runs_and_measures_the_pose(capsys):
    namespace: dict = {}
    exec(compile(_readme_python_block(), "README.md", "exec"), namespace)  # noqa: S102
    pose, truth = namespace["pose"], namespace["truth"]
    assert pose.decoded
    assert abs(pose.x_um - truth.x_um) < 0.02 and abs(pose.y_um - truth.y_um) < 0.02
    assert abs(pose.z_um - truth.z_um) < 0.3


def test_every_public_name_is_in_the_api_reference_with_a_docstring():
    api = (DOCS / "reference" / "api.md").read_text(encoding="utf-8")
    documented = {line.split()[1].rsplit(".", 1)[-1] for line in api.splitlines()
                  if line.startswith("::: ")}
    for name in hp.__all__:
        if name == "__version__":
            continue
        assert name in documented, f"holopose.{name} is not in docs/reference/api.md"
        assert (getattr(hp, name).__doc__ or "").strip(), f"holopose.{name} has no docstring"


def test_api_reference_paths_resolve_to_the_public_objects():
    import importlib
    api = (DOCS / "reference" / "api.md").read_text(encoding="utf-8")
    for line in api.splitlines():
        if not line.startswith("::: "):
            continue
        module, _, name = line.split()[1].rpartition(".")
        assert hasattr(importlib.import_module(module), name), line


@pytest.fixture(scope="module")
def pose_file(tmp_path_factory):
    from holopose.track import CsvSink, POSE_COLUMNS
    path = tmp_path_factory.mktemp("poses") / "poses.csv"
    with CsvSink(path) as sink:
        for k in range(3):
            record = {c: float("nan") for c in POSE_COLUMNS}
            record.update(frame=k, t_s=k / 25, x_um=100.0 + k, y_um=200.0, z_um=1.5,
                          alpha_rad=0.1, decoded=k != 1, mode="track" if k else "acquire",
                          note="lost # the code" if k == 1 else "", seq=k, frames_dropped=0,
                          remeasure="start" if k == 0 else "")
            sink.write(record)
    return path


def _doc_block(page: str, marker: str) -> str:
    text = (DOCS / page).read_text(encoding="utf-8")
    for block in re.findall(r"```python\n(.*?)```", text, flags=re.S):
        if marker in block:
            return block
    raise AssertionError(f"no Python block with {marker!r} in {page}")


def _run_block(block: str, path: Path) -> dict:
    namespace: dict = {}
    exec(compile(block.replace('"poses.csv"', repr(str(path))), "pose-files.md", "exec"),
         namespace)  # noqa: S102
    return namespace


def test_pose_file_recipes_read_a_tracked_file(pose_file):
    ns = _run_block(_doc_block("guide/pose-files.md", "read_poses"), pose_file)
    assert list(ns["poses"]["x_um"]) == [100.0, 101.0, 102.0]
    ns = _run_block(_doc_block("guide/pose-files.md", "csv.DictReader"), pose_file)
    assert [r["frame"] for r in ns["rows"]] == ["0", "1", "2"]
    assert ns["x"] == [100.0, 102.0]
    assert ns["rows"][1]["note"] == "lost # the code"
    ns = _run_block(_doc_block("guide/pose-files.md", "genfromtxt"), pose_file)
    assert list(ns["table"]["x_um"]) == [100.0, 101.0, 102.0]
    pytest.importorskip("pandas")
    ns = _run_block(_doc_block("guide/pose-files.md", "pd.read_csv"), pose_file)
    assert list(ns["df"]["x_um"]) == [100.0, 101.0, 102.0]
    assert ns["df"]["note"][1] == "lost # the code"


def test_a_plain_dictreader_would_trip_on_the_header_lines(pose_file):
    # why the recipe skips them: the first '#' line would become the header
    with open(pose_file, newline="") as f:
        first = next(csv.DictReader(f))
    assert "x_um" not in first


def test_version_on_the_command_line():
    from holopose.cli.main import cli
    result = CliRunner().invoke(cli, ["--version"])
    assert result.exit_code == 0
    assert hp.__version__ in result.output


def test_every_command_has_help_text():
    from holopose.cli.main import cli

    def walk(group, prefix=""):
        for name, command in group.commands.items():
            assert (command.help or "").strip(), f"holopose {prefix}{name} has no help text"
            if hasattr(command, "commands"):
                walk(command, prefix + name + " ")
    walk(cli)


def test_every_example_has_a_title_and_runs_the_public_api():
    examples = sorted((ROOT / "examples").glob("plot_*.py"))
    assert len(examples) >= 4
    for path in examples:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        doc = ast.get_docstring(tree) or ""
        assert doc.lstrip().startswith("# "), f"{path.name}: the gallery needs a '# Title'"
        assert "import holopose as hp" in path.read_text(encoding="utf-8")


def test_every_nav_page_exists():
    text = (ROOT / "mkdocs.yml").read_text(encoding="utf-8").split("\nnav:", 1)[1]
    pages = re.findall(r"^\s*- (?:[^:\n]+: )?([\w/.-]+\.md)\s*$", text, flags=re.M)
    assert len(pages) >= 20
    for page in pages:
        assert (DOCS / page).exists(), f"mkdocs.yml's nav names {page}, which does not exist"
