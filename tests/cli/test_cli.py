"""The ``qcfem`` command line: order-preserving round trips, reports, errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

import qcfem
from qcfem import examples
from qcfem.cli import main
from qcfem.examples import shapes
from qcfem.geometry.intersections import self_intersections
from qcfem.mesh.io import SUPPORTED_SUFFIXES

K = 0.25 - 0.15j


def affine(points: np.ndarray) -> np.ndarray:
    z = points[:, 0] + 1j * points[:, 1]
    w = z + K * np.conj(z)
    return np.stack([w.real, w.imag, points[:, 2]], axis=1)


@pytest.fixture(scope="module")
def shuffled():
    """A perturbed square with vertices and cells in a random order (cells rolled)."""
    points, cells = shapes.rectangle(10, 8, perturb=0.3, seed=4)
    rng = np.random.default_rng(1)
    perm = rng.permutation(points.shape[0])
    inverse = np.argsort(perm)
    points = points[perm]
    cells = inverse[cells]
    cells = cells[rng.permutation(cells.shape[0])]
    shift = rng.integers(0, 3, cells.shape[0])
    cells = np.stack([np.roll(c, -s) for c, s in zip(cells, shift, strict=True)])
    return points, cells


@pytest.mark.parametrize("suffix", SUPPORTED_SUFFIXES)
def test_map_round_trip_keeps_order(tmp_path, shuffled, suffix):
    """LSQC of an affine map through every format: output = the map, in input order."""
    points, cells = shuffled
    src, tgt, out = (tmp_path / f"{n}{suffix}" for n in ("src", "tgt", "out"))
    qcfem.write_surface(src, points, cells)
    qcfem.write_surface(tgt, affine(points), cells)
    data = qcfem.read_surface(src)  # STL renumbers its points: compare with what it reads
    image = affine(data.points)
    mu = qcfem.beltrami_coefficient(data.points, data.cells, image=image)
    np.save(tmp_path / "mu.npy", mu)
    status = main(
        [
            "map",
            str(src),
            "--target",
            str(tgt),
            "--mu",
            str(tmp_path / "mu.npy"),
            "-o",
            str(out),
            "--report",
            str(tmp_path / "r.json"),
            "--quiet",
        ]
    )
    assert status == 0
    result = qcfem.read_surface(out)
    assert np.array_equal(result.cells, data.cells)
    assert np.abs(result.points - image).max() < 1e-12
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["method"] == "lsqc" and report["folds"] == 0
    assert report["mu_abs_std"] < 1e-12
    assert abs(report["mu_abs_mean"] - abs(K)) < 1e-12


@pytest.mark.parametrize("suffix", [".vtu", ".xdmf"])
def test_output_cell_data(tmp_path, suffix):
    """VTU and XDMF outputs carry mu_re, mu_im, mu_abs of the result, per input cell."""
    points, cells = shapes.rectangle(6, 6, perturb=0.2, seed=0)
    src = tmp_path / "src.off"
    qcfem.write_surface(src, points, cells)
    qcfem.write_surface(tmp_path / "tgt.off", affine(points), cells)
    out = tmp_path / f"out{suffix}"
    assert (
        main(
            [
                "map",
                str(src),
                "--target",
                str(tmp_path / "tgt.off"),
                "-o",
                str(out),
                "--quiet",
                "--max-iter",
                "5",
            ]
        )
        == 0
    )
    import meshio

    if suffix == ".vtu":
        m = meshio.read(out)
        data = {k: np.concatenate(v) for k, v in m.cell_data.items()}
    else:
        import xml.etree.ElementTree as ET

        root = ET.parse(out).getroot()
        data = {
            a.get("Name"): np.array(a.find("DataItem").text.split(), dtype=float)
            for a in root.iter("Attribute")
        }
    mu = qcfem.beltrami_coefficient(points, cells, image=qcfem.read_surface(out).points)
    assert np.allclose(data["mu_re"], mu.real, atol=1e-12)
    assert np.allclose(data["mu_im"], mu.imag, atol=1e-12)
    assert np.allclose(data["mu_abs"], np.abs(mu), atol=1e-12)


def test_teichmuller_report(tmp_path):
    """Default method without --mu is the QC Iteration; the report has its history."""
    points, cells = shapes.rectangle(8, 8, perturb=0.3, seed=2)
    qcfem.write_surface(tmp_path / "s.ply", points, cells)
    qcfem.write_surface(tmp_path / "t.ply", points * [2.0, 1.0, 1.0], cells)
    assert (
        main(
            [
                "map",
                str(tmp_path / "s.ply"),
                "--target",
                str(tmp_path / "t.ply"),
                "-o",
                str(tmp_path / "o.ply"),
                "--report",
                str(tmp_path / "r.json"),
                "--quiet",
                "--tol",
                "0",
                "--max-iter",
                "7",
            ]
        )
        == 0
    )
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["method"] == "teichmuller" and r["iterations"] == 7 == len(r["history"])
    assert set(r["timings"]) >= {"assemble", "solve", "beltrami", "smooth", "line_search", "total"}
    for key in (
        "vertices",
        "cells",
        "qc_distortion",
        "mu_abs_mean",
        "mu_abs_max",
        "mu_abs_std",
        "folds",
        "min_angle_deg",
        "seconds",
        "area_ratio",
        "max_deviation",
        "normal_residual",
    ):
        assert key in r
    assert abs(r["mu_abs_mean"] - 1 / 3) < 1e-10


def _fails(tmp_path, capsys, args, *fragments):
    out = tmp_path / "out.vtu"
    status = main(["map", *map(str, args), "-o", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert status == 2
    assert err.startswith("qcfem: error: ") and "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]
    return err


def test_errors(tmp_path, capsys):
    """Bad input: one line on stderr naming the problem, status 2, no output file."""
    points, cells = shapes.icosphere(1)
    qcfem.write_surface(tmp_path / "sphere.off", points, cells)
    _fails(tmp_path, capsys, [tmp_path / "sphere.off"], "constraint")

    sq, sc = shapes.rectangle(4, 4)
    qcfem.write_surface(tmp_path / "sq.off", sq, sc)
    other = sc.copy()
    other[[3, 7]] = other[[3, 7], ::-1]
    qcfem.write_surface(tmp_path / "other.off", sq, other)
    _fails(tmp_path, capsys, [tmp_path / "sq.off", "--target", tmp_path / "other.off"], "3, 7")

    np.save(tmp_path / "mu.npy", np.zeros(5, complex))
    _fails(tmp_path, capsys, [tmp_path / "sq.off", "--mu", tmp_path / "mu.npy"], "(32)")
    np.save(tmp_path / "fixed.npy", np.zeros((sq.shape[0], 3)))
    _fails(tmp_path, capsys, [tmp_path / "sq.off", "--fixed", tmp_path / "fixed.npy"], "boolean")

    bad = sq.copy()
    bad[6] = np.nan
    qcfem.write_surface(tmp_path / "nan.off", bad, sc)
    _fails(tmp_path, capsys, [tmp_path / "nan.off"], "6")

    a, b = sc[0, 0], sc[0, 2]  # an interior edge of the structured square: give it a third cell
    assert sum({a, b} <= set(c) for c in sc.tolist()) == 2
    nm = np.concatenate([sc, [[a, b, sq.shape[0]]]])
    qcfem.write_surface(tmp_path / "nm.off", np.concatenate([sq, [[0.5, -0.5, 1.0]]]), nm)
    _fails(tmp_path, capsys, [tmp_path / "nm.off"], "32")

    missing = tmp_path / "missing"
    err = _fails(tmp_path, capsys, [tmp_path / "sq.off", "--report", missing / "r.json"], "missing")
    assert "does not exist" in err and not missing.exists()

    status = main(["map", str(tmp_path / "sq.off"), "-o", str(tmp_path / "o.xyz"), "--quiet"])
    assert status == 2 and ".xyz" in capsys.readouterr().err
    assert not (tmp_path / "o.xyz").exists()


def test_console_script_error_exit(tmp_path):
    """The installed entry point: status 2 and a one-line message, no traceback."""
    points, cells = shapes.icosphere(1)
    qcfem.write_surface(tmp_path / "s.obj", points, cells)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "qcfem",
            "map",
            str(tmp_path / "s.obj"),
            "-o",
            str(tmp_path / "o.obj"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 2
    assert "Traceback" not in run.stderr and "choose a constraint" in run.stderr
    assert not (tmp_path / "o.obj").exists()


def test_info(tmp_path, capsys):
    """`qcfem info` prints the topology of a mesh, its angles and no crossing."""
    points, cells = shapes.torus(12, 8)
    qcfem.write_surface(tmp_path / "t.off", points, cells)
    assert main(["info", str(tmp_path / "t.off")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["genus"] == 1 and info["boundary_loops"] == 0 and info["cells"] == 192
    corners = points[cells]
    smallest = min(
        np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", u, v), -1, 1))).min()
        for u, v in (
            (_unit(corners[:, b] - corners[:, a]), _unit(corners[:, c] - corners[:, a]))
            for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1))
        )
    )
    assert info["angles"]["min_angle_deg"] == pytest.approx(smallest, rel=1e-12)
    assert info["self_intersections"] == 0 and info["notes"] == []
    assert info["crease_vertices"] == 0


def test_info_counts_the_creases_a_remesh_keeps(tmp_path, capsys):
    import meshio

    points, cells = shapes.box(6)
    src = tmp_path / "box.off"
    meshio.write(src, meshio.Mesh(points, [("triangle", cells)]))
    assert main(["info", str(src)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["crease_vertices"] == 12 * 5 + 8
    assert any("68 vertices on sharp creases" in note for note in info["notes"])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_info_names_the_cells_where_a_surface_crosses_itself(tmp_path, capsys):
    """Two grids crossing each other as one mesh: the count and the first cells."""
    pa, ca = shapes.rectangle(4, 4)
    pb, cb = shapes.rectangle(4, 4)
    pb = np.stack([np.full(pb.shape[0], 0.4137), pb[:, 1] + 0.0371, pb[:, 0] - 0.3], axis=1)
    points, cells = np.concatenate([pa, pb]), np.concatenate([ca, cb + pa.shape[0]])
    qcfem.write_surface(tmp_path / "x.off", points, cells)
    assert main(["info", str(tmp_path / "x.off")]) == 0
    info = json.loads(capsys.readouterr().out)
    crossing = self_intersections(points, cells)
    assert info["self_intersections"] == crossing.shape[0] > 4
    a, b = crossing[0]
    assert (
        f"crosses itself: {crossing.shape[0]} pairs of cells intersect (cells {a} and {b}"
        in (info["notes"][0])
    )


def test_example_files(tmp_path):
    """`qcfem example` writes a source and a matching target."""
    assert main(["example", "square", "-o", str(tmp_path)]) == 0
    a, b = (
        qcfem.read_surface(tmp_path / "square.vtu"),
        qcfem.read_surface(tmp_path / "square-target.vtu"),
    )
    assert np.array_equal(a.cells, b.cells)
    assert np.allclose(b.points, a.points * [2.0, 1.0, 1.0])


def test_example_shipped_mesh(tmp_path, data_meshes):
    """`qcfem example gpp-torus` writes the shipped real mesh, same vertices and cells."""
    assert main(["example", "gpp-torus", "-o", str(tmp_path)]) == 0
    written = qcfem.read_surface(tmp_path / "gpp-torus.vtu")
    original = qcfem.read_surface(data_meshes / "gpp-torus.off")
    assert np.array_equal(written.cells, original.cells)
    assert np.array_equal(written.points, original.points)
    assert not (tmp_path / "gpp-torus-target.vtu").exists()
    assert examples.data_mesh("gpp-torus") == examples.data_mesh("gpp-torus.off")
    with pytest.raises(qcfem.InputError, match="no shipped mesh 'igl-beetle'"):
        examples.data_mesh("igl-beetle")


def test_petsc_options_pass_through(tmp_path, capsys):
    """--petsc-option reaches the solver (SuperLU_DIST gives the same map); a bad one
    is a one-line error, not a PETSc traceback."""
    points, cells = shapes.rectangle(6, 6, perturb=0.2, seed=3)
    qcfem.write_surface(tmp_path / "s.off", points, cells)
    qcfem.write_surface(tmp_path / "t.off", affine(points), cells)
    common = [
        "map",
        str(tmp_path / "s.off"),
        "--target",
        str(tmp_path / "t.off"),
        "--quiet",
        "--max-iter",
        "3",
        "--tol",
        "0",
    ]
    assert main([*common, "-o", str(tmp_path / "a.off")]) == 0
    assert (
        main(
            [
                *common,
                "-o",
                str(tmp_path / "b.off"),
                "--petsc-option",
                "pc_type=lu",
                "--petsc-option",
                "pc_factor_mat_solver_type=superlu_dist",
            ]
        )
        == 0
    )
    a, b = qcfem.read_surface(tmp_path / "a.off"), qcfem.read_surface(tmp_path / "b.off")
    assert np.abs(a.points - b.points).max() < 1e-12
    capsys.readouterr()
    _fails(tmp_path, capsys, [*common[1:], "--petsc-option", "pc_type=bogus"], "bogus")


def test_pictures(tmp_path):
    """--picture and --histogram write PNGs of |mu| (source and result)."""
    pytest.importorskip("pyvista")
    pytest.importorskip("matplotlib")
    points, cells = shapes.rectangle(6, 6, perturb=0.2, seed=3)
    qcfem.write_surface(tmp_path / "s.off", points, cells)
    status = main(
        [
            "map",
            str(tmp_path / "s.off"),
            "--structure",
            "equiangular",
            "-o",
            str(tmp_path / "o.off"),
            "--quiet",
            "--max-iter",
            "3",
            "--picture",
            str(tmp_path / "p.png"),
            "--histogram",
            str(tmp_path / "h.png"),
        ]
    )
    assert status == 0
    for name in ("p.png", "h.png"):
        head = (tmp_path / name).read_bytes()[:8]
        assert head == b"\x89PNG\r\n\x1a\n" and (tmp_path / name).stat().st_size > 5000


def test_iteration_options(tmp_path, capsys):
    """--clip, --window, --area-weighted reach the iteration; bad values are clear errors."""
    points, cells, target = examples.cylinder(16, 4)
    qcfem.write_surface(tmp_path / "s.vtu", points, cells)
    qcfem.write_surface(tmp_path / "t.vtu", target, cells)
    base = ["map", str(tmp_path / "s.vtu"), "--target", str(tmp_path / "t.vtu"), "--quiet"]

    def report(*extra):
        out = tmp_path / "r.json"
        assert main([*base, "-o", str(tmp_path / "o.vtu"), "--report", str(out), *extra]) == 0
        return json.loads(out.read_text())

    edge = ("--smoothing", "edge")  # the line search (the default takes full steps)
    free = report("--tol", "0", "--max-iter", "12", *edge)
    clipped = report("--tol", "0", "--max-iter", "12", "--clip", *edge)
    assert max(h["step"] for h in free["history"][:-1]) > 1.0
    assert max(h["step"] for h in clipped["history"][:-1]) == 1.0
    assert clipped["stopping"]["clip"] is True and free["stopping"]["clip"] is False
    assert free["stopping"]["smoothing"] == "edge" and free["stopping"]["step"] == "line"
    points, cells, target = examples.sector(12)
    qcfem.write_surface(tmp_path / "sector.vtu", points, cells)
    qcfem.write_surface(tmp_path / "sector-target.vtu", target, cells)
    out = tmp_path / "w.json"
    sector = [str(tmp_path / "sector.vtu"), "--target", str(tmp_path / "sector-target.vtu")]
    args = ["map", *sector, "-o", str(tmp_path / "w.vtu"), "--report", str(out), "--quiet"]
    for window in ("2", "8"):
        assert main([*args, "--window", window]) == 0
        wide = json.loads(out.read_text())
        assert wide["stopping"]["window"] == int(window) and wide["stop_reason"] == "converged"
        assert wide["iterations"] > 2 * int(window)  # the rule needs two windows
    # area weights: cells of unequal area (a jittered square onto the half annulus)
    square, square_cells = shapes.rectangle(10, 10, perturb=0.3, seed=3)
    annulus = examples.annular_sector_map(square, T=np.pi)[0]
    qcfem.write_surface(tmp_path / "sq.vtu", square, square_cells)
    qcfem.write_surface(tmp_path / "sq-target.vtu", annulus, square_cells)
    args = ["map", str(tmp_path / "sq.vtu"), "--target", str(tmp_path / "sq-target.vtu")]
    args += ["-o", str(tmp_path / "sq-out.vtu"), "--report", str(out), "--quiet", "--tol", "0"]
    args += edge  # the steps below are the line search's
    runs = []
    for extra in ([], ["--area-weighted"]):
        assert main([*args, "--max-iter", "3", *extra]) == 0
        runs.append(json.loads(out.read_text())["history"])
    plain, weighted = runs
    assert weighted[0]["qc"] == pytest.approx(plain[0]["qc"], rel=1e-12)  # same first solve
    # from mu = 0 the line search absorbs the norm, so mu_1 agrees; mu_2 does not
    assert abs(weighted[0]["step"] / plain[0]["step"] - 1) > 1e-4
    assert abs(weighted[2]["qc"] / plain[2]["qc"] - 1) > 1e-4
    capsys.readouterr()
    for flag, value, fragment in (
        ("--max-iter", "0", "--max-iter must be at least 1"),
        ("--tol", "-1", "--tol must be a finite number >= 0"),
        ("--window", "0", "--window must be at least 1"),
    ):
        _fails(tmp_path, capsys, [*base[1:], flag, value], fragment)


def test_progress_in_a_log(tmp_path):
    """Not on a terminal, progress is one line every 10 iterations, no carriage returns."""
    points, cells, target = examples.cylinder(16, 4)
    qcfem.write_surface(tmp_path / "s.vtu", points, cells)
    qcfem.write_surface(tmp_path / "t.vtu", target, cells)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "qcfem",
            "map",
            str(tmp_path / "s.vtu"),
            "--target",
            str(tmp_path / "t.vtu"),
            "-o",
            str(tmp_path / "o.vtu"),
            "--tol",
            "0",
            "--max-iter",
            "25",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    assert "\r" not in run.stderr
    lines = [line for line in run.stderr.splitlines() if "QC iteration" in line]
    assert [line.split("QC iteration ")[1].split(":")[0] for line in lines] == ["0", "10", "20"]
    assert "folds 0" in lines[-1]


# ----------------------------------------------------------------------------------------
# options, --help, --version


def test_help_and_version_load_no_dolfinx():
    """`qcfem --help` and `--version` end before dolfinx, PETSc or meshio are imported.

    (mpi4py is loaded by the dolfinx wheel's set-up in ``qcfem/__init__``.)"""
    code = (
        "import sys\n"
        "from qcfem.cli import main\n"
        "for argv in (['--help'], ['--version'], ['map', '--help']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit as exc:\n"
        "        assert exc.code == 0, exc.code\n"
        "heavy = ('dolfinx', 'petsc4py', 'ufl', 'basix', 'meshio')\n"
        "loaded = sorted(m for m in heavy if m in sys.modules)\n"
        "print('LOADED', loaded)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert f"qcfem {qcfem.__version__}" in run.stdout
    assert "LOADED []" in run.stdout


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        (["--method", "lsqc", "--max-iter", "10"], "--max-iter goes with --method teichmuller"),
        (["--method", "lsqc", "--tol", "0", "--clip"], "--tol, --clip go with --method"),
        (["--method", "lsqc", "--area-weighted"], "--area-weighted goes with"),
        (["--max-iter", "0"], "--max-iter must be at least 1"),
        (["--max-iter", "-3"], "--max-iter must be at least 1"),
        (["--window", "0"], "--window must be at least 1"),
        (["--tol", "-1"], "--tol must be a finite number >= 0"),
        (["--tol", "nan"], "--tol must be a finite number >= 0"),
        (["--constraint", "normal", "--eps", "-1"], "--eps must be a positive number"),
        (["--constraint", "normal", "--eps", "0"], "--eps must be a positive number"),
        (["--eps", "1e-3"], "--eps goes with --constraint normal"),
        (["--constraint", "area", "--eps", "1e-3"], "--eps goes with --constraint normal"),
        (["--angles", "a.npy", "--structure", "valence"], "--angles and --structure valence"),
        (["--mu", "mu.npy", "--method", "teichmuller"], "--mu goes with --method lsqc"),
    ],
)
def test_options_checked_before_any_work(tmp_path, capsys, options, fragment):
    """Options that are out of range or do not apply: one line, status 2, before reading
    anything (the source does not even exist), no progress bar or other output."""
    out = tmp_path / "out.vtu"
    status = main(["map", str(tmp_path / "missing.off"), "-o", str(out), *options])
    captured = capsys.readouterr()
    assert status == 2
    assert captured.err.startswith("qcfem: error: ") and captured.err.count("\n") == 1
    assert fragment in captured.err, captured.err
    assert "missing.off" not in captured.err and captured.out == ""
    assert not list(tmp_path.iterdir())


def test_off_output_writes_a_sidecar(tmp_path, capsys):
    """-o x.off cannot hold cell data: a warning, and x.npz with mu and the other arrays."""
    points, cells = shapes.rectangle(6, 6, perturb=0.2, seed=0)
    qcfem.write_surface(tmp_path / "src.vtu", points, cells)
    qcfem.write_surface(tmp_path / "tgt.vtu", affine(points), cells)
    out = tmp_path / "out.off"
    args = ["map", str(tmp_path / "src.vtu"), "--target", str(tmp_path / "tgt.vtu")]
    assert main([*args, "-o", str(out), "--method", "lsqc"]) == 0
    err = capsys.readouterr().err
    assert "OFF files hold no cell data" in err and "out.npz" in err
    sidecar = np.load(tmp_path / "out.npz")
    image = qcfem.read_surface(out).points
    mu = qcfem.beltrami_coefficient(points, cells, image=image)
    assert sidecar["mu"].dtype == np.complex128
    assert np.allclose(sidecar["mu"], mu, atol=1e-12)
    assert np.allclose(sidecar["mu_abs"], np.abs(mu), atol=1e-12)
    assert np.allclose(sidecar["K"], (1 + np.abs(mu)) / (1 - np.abs(mu)), atol=1e-10)
    assert np.array_equal(sidecar["source"], points)
    assert np.allclose(sidecar["displacement"], image - points, atol=1e-12)
    assert sidecar["stretch"].shape == (cells.shape[0], 3)
    assert main([*args, "-o", str(tmp_path / "out.vtu"), "--method", "lsqc"]) == 0
    assert "hold no cell data" not in capsys.readouterr().err
    assert not (tmp_path / "out.vtu.npz").exists() and sorted(tmp_path.glob("*.npz")) == [
        tmp_path / "out.npz"
    ]
