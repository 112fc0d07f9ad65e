"""Issue 26: what a new user meets in the first hour (items 2-10)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import qcfem
from qcfem.cli import main
from qcfem.examples import shapes


def affine(points: np.ndarray) -> np.ndarray:
    z = points[:, 0] + 1j * points[:, 1]
    w = z + (0.25 - 0.15j) * np.conj(z)
    return np.stack([w.real, w.imag, points[:, 2]], axis=1)


@pytest.fixture
def square(tmp_path):
    points, cells = shapes.rectangle(6, 6, perturb=0.2, seed=0)
    qcfem.write_surface(tmp_path / "s.vtu", points, cells)
    qcfem.write_surface(tmp_path / "t.vtu", affine(points), cells)
    return tmp_path / "s.vtu", tmp_path / "t.vtu"


def _error(capsys, argv, *fragments):
    quiet = ["--quiet"] if argv[0] in ("map", "remesh") else []
    status = main([*map(str, argv), *quiet])
    err = capsys.readouterr().err
    assert status == 2, err
    assert err.startswith("qcfem: error: ") and err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, err
    return err


# -- item 2: outputs checked before anything is read -----------------------------------------
@pytest.mark.parametrize(
    ("outputs", "fragment"),
    [
        (["-o", "adir"], ".off, .obj, .ply, .stl, .vtu"),
        (["-o", "folder.vtu"], "-o folder.vtu is a folder"),
        (["-o", "o.vtu", "--report", "folder.vtu"], "--report folder.vtu is a folder"),
        (["-o", "o.vtu", "--picture", "p.gif"], "--picture p.gif: give a file name ending in"),
        (["-o", "o.vtu", "--report", "o.vtu"], "-o and --report both name"),
        (["-o", "o.off", "--report", "o.npz"], "both name"),
    ],
)
@pytest.mark.parametrize("command", ["map", "remesh"])
def test_outputs_checked_before_reading(tmp_path, capsys, monkeypatch, command, outputs, fragment):
    """The source does not exist: the error is about the output, and nothing is written."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "folder.vtu").mkdir()
    _error(capsys, [command, "missing.off", *outputs], fragment)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.vtu"]


def test_remesh_options_checked_before_dolfinx():
    """--slide-boundary --constraint area is refused before dolfinx is even imported."""
    code = (
        "import sys\n"
        "from qcfem.cli import main\n"
        "status = main(['remesh', 'missing.off', '-o', 'o.vtu', '--slide-boundary',\n"
        "               '--constraint', 'area'])\n"
        "print('STATUS', status, 'dolfinx' in sys.modules)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "STATUS 2 False" in run.stdout, run.stdout + run.stderr
    assert "normal constraint" in run.stderr


@pytest.mark.parametrize("command", ["map", "remesh"])
def test_an_output_that_is_an_input(tmp_path, capsys, monkeypatch, square, command):
    """``-o`` naming the input (also through a symlink), or ``--report`` naming the
    target: one line, status 2, the inputs untouched (the input was replaced)."""
    src, tgt = square
    monkeypatch.chdir(tmp_path)
    before = (src.read_bytes(), tgt.read_bytes())
    extra = ["--target", tgt, "--method", "lsqc"] if command == "map" else []
    _error(capsys, [command, src, *extra, "-o", src], f"-o {src} is the input mesh")
    (tmp_path / "link.vtu").symlink_to(src)
    _error(capsys, [command, src, *extra, "-o", "link.vtu"], "is the input mesh")
    if command == "map":
        argv = [command, src, *extra, "-o", "o.vtu", "--report", tgt]
        _error(capsys, argv, "is the --target mesh")
    assert (src.read_bytes(), tgt.read_bytes()) == before


# -- item 3: Ctrl-C ---------------------------------------------------------------------------
def test_interrupt_in_process(tmp_path, capsys, monkeypatch, square):
    """KeyboardInterrupt anywhere: one line, status 130, no file (also between outputs)."""
    src, tgt = square
    import qcfem.cli.common as common

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(common, "write_json", interrupt)  # after the mesh was written
    out = tmp_path / "o.off"
    argv = ["map", str(src), "--target", str(tgt), "-o", str(out), "--report"]
    status = main([*argv, str(tmp_path / "r.json"), "--quiet", "--method", "lsqc"])
    err = capsys.readouterr().err
    assert status == 130
    assert err.endswith("\nqcfem: interrupted: nothing written\n") and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.vtu", "t.vtu"]


def test_interrupt_after_the_mesh_is_in_place(tmp_path, capsys, monkeypatch, square):
    """Ctrl-C after the output's last rename but before its writer returned the list
    of what it wrote (the sweep's 6 of 6 tries left the mesh): removed all the same."""
    src, tgt = square
    import qcfem.api

    real = qcfem.api.write_result

    def written_then_interrupted(*args, **kwargs):
        real(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(qcfem.api, "write_result", written_then_interrupted)
    out = tmp_path / "o.obj"  # with its .npz sidecar
    argv = ["map", str(src), "--target", str(tgt), "-o", str(out), "--quiet"]
    assert main([*argv, "--method", "lsqc"]) == 130
    assert capsys.readouterr().err.endswith("interrupted: nothing written\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.vtu", "t.vtu"]


def test_picture_on_a_full_disk(tmp_path, capsys, square):
    """ENOSPC while the picture is written: one line, status 2, nothing left (was a
    PIL traceback)."""
    src, tgt = square
    (tmp_path / "full.png").symlink_to("/dev/full")
    out = tmp_path / "o.vtu"
    argv = ["map", str(src), "--target", str(tgt), "-o", str(out), "--quiet", "--method"]
    argv += ["lsqc", "--report", str(tmp_path / "r.json"), "--histogram"]
    assert main([*argv, str(tmp_path / "full.png")]) == 2
    err = capsys.readouterr().err
    assert "could not write" in err and "No space left on device" in err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full.png", "s.vtu", "t.vtu"]


@pytest.mark.parametrize(
    ("signum", "status", "what"),
    [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
    ids=["SIGINT", "SIGTERM"],
)
def test_signal_console(tmp_path, signum, status, what):
    """SIGINT or SIGTERM during the QC Iteration of the installed command: one line, its
    status, no file (on SIGTERM PETSc's own handler used to abort at once and leave a
    half-written temporary file)."""
    points, cells = shapes.rectangle(40, 40, perturb=0.2, seed=1)
    qcfem.write_surface(tmp_path / "s.vtu", points, cells)
    bent = affine(points)
    bent[:, 0] += 0.2 * bent[:, 1] ** 2  # not affine: the iteration runs until stopped
    qcfem.write_surface(tmp_path / "t.vtu", bent, cells)
    argv = [sys.executable, "-m", "qcfem", "map", str(tmp_path / "s.vtu")]
    argv += ["--target", str(tmp_path / "t.vtu"), "-o", str(tmp_path / "o.vtu")]
    argv += ["--max-iter", "100000", "--tol", "0"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stderr is not None
    for line in proc.stderr:  # not a terminal: a log line every 10 iterations
        if "QC iteration" in line:
            break
    time.sleep(0.3)
    proc.send_signal(signum)
    rest = proc.stderr.read()
    assert proc.wait(timeout=60) == status, rest
    assert "Traceback" not in rest and rest.strip().endswith(f"{what}: nothing written")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.vtu", "t.vtu"]


# -- item 4: PETSc options that PETSc did not use ---------------------------------------------
@pytest.mark.parametrize("option", ["foo", "ksp_tyep=gmres"])
def test_unused_petsc_option(tmp_path, capsys, square, option):
    src, tgt = square
    argv = ["map", src, "--target", tgt, "-o", tmp_path / "o.vtu", "--petsc-option", option]
    _error(capsys, argv, f"PETSc did not use the solver option {option}")
    assert not (tmp_path / "o.vtu").exists()


def test_unused_petsc_option_api(square):
    """The numpy API gets the same error, from the solver layer."""
    points, cells = shapes.rectangle(6, 6)
    solver = qcfem.SolverOptions(petsc_options={"ksp_tyep": "gmres"})
    with pytest.raises(qcfem.InputError, match="ksp_tyep"):
        qcfem.lsqc_map(points, cells, target=affine(points), solver=solver)
    used = qcfem.SolverOptions(petsc_options={"pc_type": "lu", "ksp_type": "gmres"})
    assert qcfem.lsqc_map(points, cells, target=affine(points), solver=used).report["folds"] == 0


# -- item 5: no VTK warning -------------------------------------------------------------------
def test_picture_prints_no_vtk_warning(tmp_path, square):
    pytest.importorskip("pyvista")
    src, tgt = square
    argv = [sys.executable, "-m", "qcfem", "map", str(src), "--target", str(tgt)]
    argv += ["-o", str(tmp_path / "o.vtu"), "--picture", str(tmp_path / "p.png"), "--quiet"]
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    run = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr
    assert "WARN" not in run.stderr and "\x1b[" not in run.stderr, run.stderr
    assert (tmp_path / "p.png").stat().st_size > 1000


# -- item 7: dolfinx in the venv --------------------------------------------------------------
def test_dolfinx_after_qcfem():
    """What the README says to import first makes `import dolfinx` work."""
    code = "import qcfem\nimport dolfinx\nprint(dolfinx.__version__)"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    readme = (qcfem_root() / "README.md").read_text()
    assert "before `import dolfinx`" in readme


def qcfem_root():
    from pathlib import Path

    return Path(__file__).resolve().parents[2]


# -- item 8: messages -------------------------------------------------------------------------
def test_messages(tmp_path, capsys, square):
    src, _ = square
    (tmp_path / "empty.off").write_text("")
    _error(capsys, ["info", tmp_path / "empty.off"], "empty.off is empty")
    (tmp_path / "empty.vtu").write_text("")
    _error(capsys, ["info", tmp_path / "empty.vtu"], "empty.vtu is empty")
    (tmp_path / "cut.vtu").write_bytes(src.read_bytes()[:300])
    err = _error(capsys, ["info", tmp_path / "cut.vtu"], "ReadError")
    assert "truncated" in err or "ReadError:" in err or "ReadError (" in err
    err = _error(capsys, ["map", src, "--mu", src, "-o", tmp_path / "o.vtu"], "expected a .npy")
    assert "pickle" not in err
    np.save(tmp_path / "obj.npy", np.array([{}], dtype=object), allow_pickle=True)
    err = _error(capsys, ["map", src, "--mu", tmp_path / "obj.npy", "-o", tmp_path / "o.vtu"])
    assert "allow_pickle" not in err and "Python objects" in err


def _help(*argv: str) -> str:
    with pytest.raises(SystemExit):
        main([*argv, "--help"])
    return ""


def test_help_texts(capsys):
    _help("info")
    text = capsys.readouterr().out
    assert "validate" in text.lower() and "JSON" in text
    _help("map")
    text = " ".join(capsys.readouterr().out.split())
    assert "QC_mu(f)" in text
    assert "--constraint {none,normal,area} none (default)" in text
    _help("remesh")
    text = " ".join(capsys.readouterr().out.split())
    assert "triangle or quadrilateral mesh" in text
    assert "--constraint {normal,area} normal (default)" in text
    reference = " ".join((qcfem_root() / "docs" / "cli.md").read_text().split())
    assert "QC_mu(f)" in reference and "triangle or quadrilateral mesh" in reference


# -- item 9: saving results -------------------------------------------------------------------
FIELDS = {"mu_re", "mu_im", "mu_abs", "K", "stretch"}


def test_map_result_save(tmp_path, square):
    import meshio

    points, cells = shapes.rectangle(6, 6, perturb=0.2, seed=0)
    result = qcfem.lsqc_map(points, cells, target=affine(points))
    result.save(tmp_path / "m.vtu")
    mesh = meshio.read(tmp_path / "m.vtu")
    assert FIELDS <= set(mesh.cell_data) and {"source", "displacement"} <= set(mesh.point_data)
    assert np.allclose(mesh.points, result.points)
    assert np.allclose(mesh.cell_data["mu_abs"][0], np.abs(result.mu))
    result.save(tmp_path / "m.off")
    assert FIELDS <= set(np.load(tmp_path / "m.npz"))
    # the CLI writes the same fields: one code path
    src, tgt = square
    assert main(["map", str(src), "--target", str(tgt), "-o", str(tmp_path / "c.vtu")]) == 0
    assert set(meshio.read(tmp_path / "c.vtu").cell_data) == set(mesh.cell_data)


def test_remesh_result_save(tmp_path):
    import meshio

    points, cells = shapes.rectangle(6, 6, perturb=0.3, seed=2)
    iteration = qcfem.IterationOptions(max_iter=5)
    result = qcfem.remesh(points, cells, iteration=iteration, finish=False)
    result.save(tmp_path / "r.vtu")
    mesh = meshio.read(tmp_path / "r.vtu")
    assert FIELDS <= set(mesh.cell_data)
    assert np.allclose(mesh.point_data["source"], points)
    assert np.allclose(mesh.points, result.points)


# -- item 10: remesh pictures -----------------------------------------------------------------
def test_remesh_picture_rows(tmp_path):
    """Two rows (angle quality, then |mu|), a colour-bar column; drawn, not blank."""
    pytest.importorskip("pyvista")
    import matplotlib.image

    from qcfem.post import plot

    points, cells = shapes.rectangle(8, 8, perturb=0.3, seed=2)
    qcfem.write_surface(tmp_path / "s.vtu", points, cells)
    argv = ["remesh", str(tmp_path / "s.vtu"), "-o", str(tmp_path / "r.vtu"), "--max-iter", "5"]
    argv += ["--picture", str(tmp_path / "p.png"), "--report", str(tmp_path / "r.json")]
    assert main([*argv, "--quiet"]) == 0
    pixels = matplotlib.image.imread(tmp_path / "p.png")[:, :, :3]
    assert pixels.shape == (2 * 420, 2 * 400 + plot.BAR_WIDTH, 3)
    for rows in (pixels[:420], pixels[420:]):
        for panel in (rows[:, :400], rows[:, 400:800], rows[:, 800:]):
            assert panel.std() > 0.02
            off = np.abs(panel - panel[0, 0]).max(axis=2) > 0.1
            assert off.mean() > 0.01
    assert json.loads((tmp_path / "r.json").read_text())["cells"] == len(cells)
