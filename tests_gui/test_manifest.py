"""The npe2 manifest, and the promise that ``import holopose`` stays free of napari and Qt."""
import shutil
import subprocess
import sys
from pathlib import Path


def test_npe2_validates_the_manifest_and_imports_every_command():
    npe2 = shutil.which("npe2") or str(Path(sys.executable).parent / "npe2")
    out = subprocess.run([npe2, "validate", "holopose", "--imports"], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "valid" in (out.stdout + out.stderr)


def test_napari_finds_every_contribution():
    from npe2 import PluginManager
    pm = PluginManager.instance()
    pm.discover()
    mf = pm.get_manifest("holopose")
    assert {w.display_name for w in mf.contributions.widgets} == {
        "Set-up", "Refocus and Z", "Decode X, Y, alpha", "Track"}
    assert {s.key for s in mf.contributions.sample_data} == {"hologram", "stream"}
    patterns = mf.contributions.readers[0].filename_patterns
    assert {"*.tif", "*.npy", "*.bin", "*.jpg", "*.png", "*.csv", "*.jsonl"} <= set(patterns)


def test_import_holopose_imports_neither_napari_nor_qt():
    code = ("import sys, holopose, holopose.napari_plugin, holopose.napari_plugin.refocus, "
            "holopose.napari_plugin.overlay; "
            "print(sorted(m for m in ('napari', 'qtpy', 'PyQt5', 'PyQt6', 'PySide6', 'vispy') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
