"""orepack as an installed package: the env registered on ``import orepack``, an outside RL
library on it, and the wheel installed into a fresh venv outside the repository."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import threading
import time
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAB_PACKAGE = "orepack_lab"  # the lab's import name (its code lies in app/)


def _python(code: str, cwd: Path | None = None, timeout: float = 300) -> str:
    """Run ``code`` in a fresh interpreter (nothing of this test process imported)."""
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_import_orepack_registers_the_env_without_torch():
    out = _python(
        "import sys, gymnasium as gym, orepack\n"
        "assert 'torch' not in sys.modules, 'import orepack pulled in torch'\n"
        "assert orepack.ENV_ID in gym.registry\n"
        "gym.register_envs(orepack)\n"
        "env = gym.make('orepack/OrePack-v0', library='library1', instance='S-10-1', mode='op2s')\n"
        "obs, info = env.reset(seed=0)\n"
        "obs, r, term, trunc, info = env.step(int(info['action_mask'].argmax()))\n"
        "print(sorted(obs), info['placed'])\n"
    )
    assert out.strip() == "['action_mask', 'bin', 'next_nfm', 'nfm'] 1"


@pytest.mark.slow
def test_maskable_ppo_and_check_env_as_an_outside_client():
    """sb3-contrib's MaskablePPO trains on ``gym.make`` after a bare ``import orepack`` (the
    ``[rl]`` extra), its masked predictions are allowed actions, and Gymnasium's checker
    passes on the made env."""
    pytest.importorskip("sb3_contrib")
    out = _python(
        """
import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env
from sb3_contrib import MaskablePPO

import orepack

env = gym.make("orepack/OrePack-v0", library="library1", instance="S-5-1")
check_env(env.unwrapped, skip_render_check=True)
model = MaskablePPO("MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0,
                    verbose=0, device="cpu")
model.learn(128)
assert model.num_timesteps == 128
obs, info = env.reset(seed=3)
allowed = 0
for _ in range(20):
    mask = env.unwrapped.action_masks()
    a, _ = model.predict(obs, action_masks=mask, deterministic=True)
    allowed += bool(mask[int(a)])
    obs, r, term, trunc, info = env.step(int(a))
    if term or trunc:
        break
print(allowed, info["dangerous"], np.isfinite(r))
""",
        timeout=600,
    )
    allowed, dangerous, finite = out.split()
    assert int(allowed) >= 1 and dangerous == "0" and finite == "True"


def test_test_client_uses_the_recommended_http_client():
    """Starlette's TestClient finds httpx2 (the ``[test]`` extra), so it does not warn that
    httpx with it is deprecated."""
    _python(
        "import warnings\n"
        "warnings.filterwarnings('error', message='.*httpx.*deprecated')\n"
        "from fastapi.testclient import TestClient\n"
    )


# ---------------------------------------------------------------------------- the wheel

#: What the wheel is built from (the links orepack/sample_libraries and app/static point at
#: the top-level folders, copied beside them).
PACKAGE_SOURCES = (
    "pyproject.toml",
    "setup.py",
    "README.md",
    "orepack",
    "app",
    "sample_libraries",
    "static",
)


def _borrowed_site(dest: Path) -> Path:
    """A folder of links to this interpreter's installed packages, without orepack itself
    (its editable hook and metadata), so the fresh venv gets the dependencies without a
    multi-gigabyte install. ``OREPACK_WHEEL_TEST_FULL=1`` installs them from the index
    instead (minutes)."""
    site = Path(sysconfig.get_paths()["purelib"])
    dest.mkdir()
    ours = re.compile(r"^(orepack|__editable__|app$|orepack_lab)", re.I)
    for p in site.iterdir():
        if not ours.match(p.name):
            (dest / p.name).symlink_to(p)
    return dest


def _wait_for(pattern: str, lines: list[str], proc: subprocess.Popen, timeout: float) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for ln in lines:
            m = re.search(pattern, ln)
            if m:
                return m.group(1)
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    raise AssertionError(f"lab never printed {pattern!r}; it said:\n" + "".join(lines)[-3000:])


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_repository(tmp_path):
    import httpx2 as httpx

    t0 = time.perf_counter()
    src = tmp_path / "src"
    src.mkdir()
    for name in PACKAGE_SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(
                p, src / name, symlinks=True, ignore=shutil.ignore_patterns("__pycache__")
            )
        else:
            shutil.copy2(p, src / name)
    dist = tmp_path / "dist"
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (wheel,) = dist.glob("orepack-*.whl")
    t_build = time.perf_counter() - t0

    import zipfile

    names = zipfile.ZipFile(wheel).namelist()
    for need in (
        "orepack/sample_libraries/library1.json",
        "orepack/sample_libraries/instances.json",
        "orepack/models/mwrl-library1-op1s.safetensors",
        f"{LAB_PACKAGE}/static/index.html",
        f"{LAB_PACKAGE}/static/vendor/uPlot.iife.min.js",
    ):
        assert need in names, f"{need} is not in the wheel"
    assert not [n for n in names if n.endswith("make_samples.py") or "/esicup/" in n]

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    full = os.environ.get("OREPACK_WHEEL_TEST_FULL") == "1"
    if full:
        cmd = [str(py), "-m", "pip", "install", "-q", "-c", str(ROOT / "constraints.txt")]
    else:
        deps = _borrowed_site(tmp_path / "deps")
        purelib = subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        (Path(purelib) / "_orepack_test_deps.pth").write_text(
            f"import site; site.addsitedir({str(deps)!r})\n"
        )
        cmd = [str(py), "-m", "pip", "install", "-q", "--no-deps"]
    r = subprocess.run([*cmd, str(wheel)], capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    # orepack's own requirements are met (other packages' complaints are not ours to check)
    r = subprocess.run([str(py), "-m", "pip", "check"], capture_output=True, text=True)
    unmet = [ln for ln in r.stdout.splitlines() if ln.lower().startswith("orepack ")]
    assert not unmet, f"the wheel's requirements are not met: {unmet}"
    t_install = time.perf_counter() - t0 - t_build

    # ------------------------------------------------------------ run it from another folder
    user = tmp_path / "elsewhere"
    user.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{env_dir / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    orepack = str(env_dir / "bin" / "orepack")

    def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
        return subprocess.run(
            list(args), cwd=user, env=env, capture_output=True, text=True, timeout=timeout
        )

    r = run(
        str(py), "-c", "import orepack, orepack.ores as o; print(orepack.__file__, o.SAMPLE_DIR)"
    )
    assert r.returncode == 0, r.stderr
    assert all(p.startswith(str(env_dir)) for p in r.stdout.split()), r.stdout

    # the lab is orepack_lab: a user's own ``app`` is theirs, and none is installed
    r = run(str(py), "-c", "import orepack_lab, sys; print(orepack_lab.__file__); import app")
    assert r.returncode == 1 and "No module named 'app'" in r.stderr, r.stderr
    assert r.stdout.startswith(str(env_dir / "lib")), r.stdout
    (user / "app").mkdir()
    (user / "app" / "__init__.py").write_text("WHOSE = 'mine'\n")
    r = run(str(py), "-c", "import orepack_lab.main, app; print(app.WHOSE)")
    assert r.returncode == 0 and r.stdout.strip() == "mine", r.stderr
    top = zipfile.ZipFile(wheel).read("orepack-0.1.0.dist-info/top_level.txt").decode().split()
    assert sorted(top) == ["orepack", "orepack_lab"]

    r = run(orepack, "--version")
    assert r.returncode == 0 and r.stdout.strip() == "orepack 0.1.0"

    r = run(orepack, "evaluate", "--library", "library1", "--instance", "S-5-1", "--episodes",
            "3", "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    import json

    res = json.loads(r.stdout)
    assert res["policy"] == "mwrl" and res["episodes"] == 3 and 0.5 < res["pd_mean"] <= 1

    photo = ROOT / "docs" / "figures" / "ore_photo.jpg"
    r = run(orepack, "perceive", str(photo), "--kind", "ore", "--unit-mm", "40",
            "--marker-mm", "50")  # fmt: skip
    assert r.returncode == 0 and r.stdout == ".##..\n####.\n#####\n####.\n.#...\n", r.stderr

    proc = subprocess.Popen(
        [orepack, "lab", "--port", "0", "--viser-port", "0", "--data-dir", str(user / "data")],
        cwd=user,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")))
    reader.daemon = True
    reader.start()
    try:
        base = _wait_for(r"pages and API\s+(http://\S+?)/?\s", lines, proc, 300)
        vbase = _wait_for(r"Viser view\s+(http://\S+?)/?\s", lines, proc, 10)
        for path in ("/", "/play"):
            page = httpx.get(base + path, timeout=30)
            assert page.status_code == 200 and "<html" in page.text.lower(), path
        libs = httpx.get(base + "/api/libraries", timeout=30)
        assert libs.status_code == 200 and "library1" in libs.text
        assert httpx.get(base + "/static/js/play.js", timeout=30).status_code == 200
        client = httpx.get(vbase + "/", timeout=30)
        assert client.status_code == 200 and "<html" in client.text.lower()  # the Viser client
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    t_total = time.perf_counter() - t0
    print(
        f"wheel test: build {t_build:.0f} s, install {t_install:.0f} s "
        f"({'full' if full else 'dependencies borrowed'}), total {t_total:.0f} s"
    )


def test_files_the_readme_examples_write_are_ignored_by_git():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    written = ["found.png", "ore_debug.png", "sim_run/episode.gif", "runs/mine/x.json"]
    r = subprocess.run(
        ["git", "check-ignore", *written], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert r.stdout.split() == written
