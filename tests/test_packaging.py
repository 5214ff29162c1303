"""A built wheel carries everything the package reads at run time.

The tests run on an editable install, which reads the source tree, so they cannot see a data file
the wheel leaves out: `pip install /path/to/stewart-rt`, the runbook's install, then fails at the
first preset it loads. Found by installing the unit as the runbook says.
"""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).parents[1]


def test_the_wheel_carries_every_preset_gain_set_and_schema(tmp_path):
    # build from the tracked files alone: a build/ folder left in the tree would hide a gap
    src = tmp_path / "src"
    tracked = subprocess.run(["git", "-C", str(REPO), "ls-files"], capture_output=True, text=True, check=True)
    for name in tracked.stdout.splitlines():
        if (REPO / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, src / name)
    pip_wheel = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q"]  # builds in isolation, as pip install does
    r = subprocess.run(
        [*pip_wheel, "-w", str(tmp_path), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = tmp_path.glob("stewart_rt-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    data = [
        p.relative_to(REPO).as_posix()
        for pattern in ("stewart_rt/**/*.toml", "stewart_rt/**/*.json")
        for p in REPO.glob(pattern)
    ]
    assert any(d.startswith("stewart_rt/config/presets/") for d in data)
    missing = sorted(d for d in data if d not in names)
    assert not missing, f"the wheel leaves out {missing}"
    for package in ("stewart_rt/cli/__init__.py", "drivers/maestro.py", "sim_plant/plant.py"):
        assert package in names
