"""The command line as a script uses it: JSON last, files written, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

CLI = [sys.executable, "-m", "octscan.cli"]
METRIC_KEYS = {
    "steps", "tracking_steps", "orientation_err_mean", "orientation_err_max",
    "image_err_px_mean", "image_err_px_max", "depth_err_mm_mean", "depth_err_mm_max",
    "err3d_mm_mean", "err3d_mm_max", "contact_ratio", "path_coverage", "step_ms_p50",
    "step_ms_p99",
}  # fmt: skip


def run(*args: str) -> subprocess.CompletedProcess[str]:
    """The console script as a user runs it: a new interpreter."""
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120)


def run_here(capsys: pytest.CaptureFixture[str], *args: str) -> subprocess.CompletedProcess[str]:
    """The same command in this process (``octscan.cli.main(argv)``): its exit code and what it
    printed, without a new interpreter's imports (2.5 s each). For commands that fail in their
    configuration, before they open anything; the script's own path is ``run``'s."""
    from octscan.cli import main

    code = main(list(args))
    printed = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), code, printed.out, printed.err)


def test_version_is_the_packages_own(capsys):
    import tomllib
    from pathlib import Path

    import octscan
    from octscan.cli import main

    pyproject = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    version = pyproject["project"]["version"]
    assert (
        capsys.readouterr().out.strip() == f"octscan {version}" and octscan.__version__ == version
    )


def test_sim_run_prints_the_metrics_json_last_and_writes_its_files(tmp_path):
    out = tmp_path / "scan"
    # The paper's setup: one step per desired point (tests/conftest.py).
    proc = run("sim", "run", "--out", str(out), "--set", "path.bscan_spacing_mm=1.0")
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    assert METRIC_KEYS <= metrics.keys()
    assert metrics["path_coverage"] == 1.0
    assert json.loads((out / "metrics.json").read_text()) == metrics
    header = (out / "timeline.csv").read_text().splitlines()[0].split(",")
    assert {"step", "mode", "k", "image_err_px", "depth_err_mm"} <= set(header)
    assert (out / "scan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_config_show_resolves_overrides_and_normalizes_the_normal():
    proc = run("config", "show", "--set", "scene.normal=[0,0,-2]", "--set", "sim.seed=7")
    assert proc.returncode == 0, proc.stderr
    config = json.loads(proc.stdout)
    assert config["scene"]["normal"] == [0.0, 0.0, -1.0]
    assert config["sim"]["seed"] == 7
    assert config["camera"]["width_px"] == 640


@pytest.mark.parametrize(
    ("override", "key", "problem"),
    [
        ("sim.nosuchkey=1", "sim.nosuchkey", "unknown key"),
        ("camera.width_px=wide", "camera.width_px", "integer"),
        ("scene.normal=[0,0,0]", "scene.normal", "zero vector"),
        ("scene.normal=[.nan,0,-1]", "scene.normal", "finite"),
        ("scene.normal=[0,0,1]", "scene.normal", "towards the camera"),
        ("path.image_points=[[10,10],[900,10]]", "path.image_points[1]", "outside"),
        ("path.image_points=[]", "path.image_points", "empty"),
        ("robot.q_initial=[0,0,200,0,0]", "robot.q_initial", "within"),
        ("robot.q_min=[1,2]", "robot.q_min", "needs 5 values"),
    ],
)
def test_a_bad_config_exits_nonzero_with_one_line_naming_the_key(override, key, problem, capsys):
    extra = ["--set", "path.kind=image_polyline"] if override.startswith("path") else []
    proc = run_here(capsys, "sim", "run", *extra, "--set", override)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert key in lines[0] and problem in lines[0]
    assert proc.stdout == ""


def test_an_unreadable_config_file_is_one_line(tmp_path):
    proc = run("sim", "run", "--config", str(tmp_path / "missing.yaml"))
    assert proc.returncode == 2
    assert "cannot read config file" in proc.stderr and "Traceback" not in proc.stderr


def test_table1_writes_a_list_of_rows(tmp_path):
    proc = run("sim", "table1", "--seeds", "1", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((tmp_path / "table1.json").read_text())
    assert [row["psi_deg"] for row in rows] == [0.0, 33.0, 62.0, 84.0]
    assert METRIC_KEYS - {"steps"} <= rows[0].keys()
    assert "| psi (deg) |" in proc.stdout


def test_overrides_take_yaml_values_with_scientific_notation():
    proc = run(
        "config",
        "show",
        "--set",
        "control.weights.camera=1e-4",
        "--set",
        "scene.normal=[1e-3,0,-1]",
    )
    assert proc.returncode == 0, proc.stderr
    config = json.loads(proc.stdout)
    assert config["control"]["weights"]["camera"] == 1e-4
    assert config["scene"]["normal"][2] < -0.99


def _free_endpoint() -> str:
    from octscan.processes import free_loopback_port

    return f"tcp/127.0.0.1:{free_loopback_port()}"


def test_bridge_sim_runs_for_its_duration_and_says_where_it_listens():
    endpoint = _free_endpoint()
    proc = run("bridge-sim", "--endpoint", endpoint, "--lockstep", "--duration", "0.5")
    assert proc.returncode == 0, proc.stderr
    assert f"robot 'twin' on {endpoint}, lockstep" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (["--duration", "0"], "--duration: must be > 0"),
        (["--endpoint", "nonsense"], "bridge.endpoint: cannot open zenoh"),
        (["--set", "twin.joint_speed_max=[1,2,3]"], "twin.joint_speed_max"),
        (["--set", "bridge.robot_id=Robot-1"], "bridge.robot_id"),
        (["--set", "bridge.zenoh_config=/nonexistent.json5"], "no such file"),
    ],
)
def test_bridge_sim_bad_input_is_one_line(args, problem):
    proc = run("bridge-sim", *args)
    assert proc.returncode == 2, proc.stderr
    assert problem in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_sim_run_through_the_bridge_prints_the_same_keys():
    proc = run("sim", "run", "--set", "sim.transport=bridge", "--set", "twin.time_mode=lockstep",
               "--set", "path.radius_mm=5", "--set", "path.bscan_spacing_mm=1.0")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    assert METRIC_KEYS <= set(metrics) and metrics["transport"] == "bridge"


def test_twin_samples_writes_the_pngs(tmp_path):
    proc = run("twin", "samples", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    names = {p.name for p in tmp_path.glob("*.png")}
    assert {"twin_endoscope.png", "twin_bscan_no_object.png", "twin_bscan_near.png",
            "twin_bscan_contact.png"} <= names  # fmt: skip


PERCEPTION_KEYS = {
    "perception_mode", "marker_err_px_mean", "marker_err_px_max", "probe_position_err_mm_mean",
    "probe_direction_err_deg_mean", "normal_err_deg_median", "path_err_px_mean",
    "contact_accuracy", "contact_confusion", "perception_ms_p99", "board_ms_p99",
}  # fmt: skip


def test_sim_run_in_images_mode_adds_the_perception_errors(tmp_path):
    proc = run("sim", "run", "--set", "perception.mode=images", "--set", "control.max_steps=40",
               "--out", str(tmp_path))  # fmt: skip
    # 40 steps do not finish the circle: the metrics are printed, the exit code says so.
    assert proc.returncode == 1, proc.stderr
    assert "the path was not done: step budget" in proc.stderr, proc.stderr
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (METRIC_KEYS | PERCEPTION_KEYS) <= set(metrics)
    assert metrics["perception_mode"] == "images"
    assert metrics["marker_err_px_mean"] is not None
    confusion = metrics["contact_confusion"]
    assert set(confusion) == {"no_object", "near", "contact"}
    assert sum(sum(row.values()) for row in confusion.values()) == 40
    header = (tmp_path / "timeline.csv").read_text().splitlines()[0].split(",")
    assert {"contact_detected", "marker0_err_px", "normal_err_deg", "path_err_px"} <= set(header)


def test_model_mode_keeps_the_perception_keys_as_null():
    proc = run("sim", "run", "--set", "path.radius_mm=5")
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    assert PERCEPTION_KEYS <= set(metrics)
    assert metrics["perception_mode"] == "model" and metrics["marker_err_px_mean"] is None


def test_perception_samples_writes_the_pictures(tmp_path):
    proc = run("perception", "samples", "--out", str(tmp_path), "--step", "40")
    assert proc.returncode == 0, proc.stderr
    for name in ("perception_endoscope.png", "perception_bscan.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_perception_samples_bad_step_is_one_line():
    proc = run("perception", "samples", "--out", "unused", "--step", "0")
    assert proc.returncode == 2
    assert "must be >= 1" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (None, "cannot read it"),
        ("{nope", "not JSON"),
        ("[1, 2]", "must be an object"),
        ('{"image_points": []}', "non-empty list"),
        ('{"image_points": [[1, 2, 3]]}', "image_points[0] must be [u, v]"),
        ('{"image_points": [[1, 2]], "speed": 2}', "unknown key(s) speed"),
        ('{"image_points": [[1, 2]], "visibility_rect_px": [1]}', "visibility_rect_px"),
    ],
)
def test_scan_with_a_bad_path_file_is_one_line(tmp_path, content, problem):
    path = tmp_path / "path.json"
    if content is not None:
        path.write_text(content)
    proc = run("scan", "--path", str(path), "--server", "http://127.0.0.1:9")
    assert proc.returncode == 2
    assert problem in proc.stderr and "Traceback" not in proc.stderr


def test_scan_without_a_service_says_it_cannot_reach_it(tmp_path):
    path = tmp_path / "path.json"
    path.write_text('{"image_points": [[200, 300], [320, 200]]}')
    proc = run("scan", "--path", str(path), "--server", "http://127.0.0.1:9")
    assert proc.returncode == 2
    assert "cannot reach the octscan service" in proc.stderr and "Traceback" not in proc.stderr


def test_home_without_a_service_says_it_cannot_reach_it():
    proc = run("home", "--server", "http://127.0.0.1:9")
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
    assert "cannot reach the octscan service" in proc.stderr and "Traceback" not in proc.stderr


def test_serve_on_a_port_in_use_is_one_line():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = run("serve", "--port", str(port), "--set", "service.viser_port=0",
                   "--set", f"bridge.endpoint={json.dumps(_free_endpoint())}")  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "cannot listen" in proc.stderr and "Traceback" not in proc.stderr


def test_table1_takes_one_table_per_tissue_and_refuses_an_unknown_one(tmp_path):
    proc = run(
        "sim", "table1", "--seeds", "1", "--tissues", "rigid,penetrable", "--out", str(tmp_path)
    )
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((tmp_path / "table1.json").read_text())
    assert [(row["tissue"], row["psi_deg"]) for row in rows][::4] == [
        ("rigid", 0.0),
        ("penetrable", 0.0),
    ]
    assert "tissue: penetrable" in proc.stdout and "d travel/net" in proc.stdout
    bad = run("sim", "table1", "--seeds", "1", "--tissues", "rigid,jelly")
    assert bad.returncode != 0
    assert "--tissues: jelly" in bad.stderr and "Traceback" not in bad.stderr
