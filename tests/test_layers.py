"""The code follows its map (DESIGN.md section 4): no module imports a layer above its own, at
module level or inside a function, and the two packages of the Z layer do not import each other
both ways."""
import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "holopose"

#: Layer of each top-level package or module of holopose, lowest first.
LAYERS = {
    "runtime": 0,
    "optics": 1,
    "pattern": 2,
    "simulate": 3, "io": 3,
    "focus": 4, "models": 4,
    "pose": 5,
    "track": 6,
    "cli": 7, "report": 7, "demo": 7, "bench": 7, "twin": 7, "calibration_figure": 7,
    "napari_plugin": 7,
}


def _package(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "holopose" or len(parts) < 2:
        return None
    return parts[1]


def _imports() -> list[tuple[str, str, int]]:
    """(importing package, imported package, line) for every holopose import in the source."""
    found = []
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC)
        if rel.parts == ("__init__.py",):
            continue  # the top-level namespace re-exports every layer, lazily
        own = rel.parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                other = _package(name)
                if other and other != own:
                    found.append((f"{rel}", own, other, node.lineno))
    return found


def test_every_package_has_a_layer():
    packages = {p.name.removesuffix(".py") for p in SRC.iterdir()
                if (p.suffix == ".py" or p.is_dir()) and not p.name.startswith("_")
                and p.name not in ("data", "py.typed")}
    assert packages <= set(LAYERS), f"no layer for {sorted(packages - set(LAYERS))}"


def test_no_module_imports_an_upper_layer():
    upward = [f"{path}:{line} ({own} imports {other})"
              for path, own, other, line in _imports() if LAYERS[other] > LAYERS[own]]
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_the_runtime_module_imports_nothing_of_holopose():
    assert not [i for i in _imports() if i[1] == "runtime"]


def test_focus_and_models_do_not_import_each_other_both_ways():
    pairs = {(own, other) for _, own, other, _ in _imports()}
    assert not {("focus", "models"), ("models", "focus")} <= pairs
