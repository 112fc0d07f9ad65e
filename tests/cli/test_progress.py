"""The progress of ``qcfem map`` and ``qcfem remesh`` (issue 25): a remesh runs one QC
Iteration per blend and start, each begun with its label (``Progress.begin``): a bar
of its own on a terminal, labelled log lines otherwise; ``qcfem map`` is unchanged."""

import io
import logging
import sys
from types import SimpleNamespace

import pytest

from qcfem.cli.common import Progress

FIRST = "valence*1+native*0, from mu = 0"
SECOND = "valence*0.5+native*0.5, from the input"


def record(iteration: int, energy: float | None = 2.0) -> SimpleNamespace:
    """What Progress reads of an IterationRecord (QC / E = 0.25 / (iteration + 1))."""
    return SimpleNamespace(
        iteration=iteration,
        qc=0.5 / (iteration + 1),
        mu_abs_max=0.25,
        mu_abs_mean=0.125,
        folds=0,
        energy=energy,
    )


class Terminal(io.StringIO):
    """A stderr that is a terminal."""

    def isatty(self) -> bool:
        return True


@pytest.fixture
def log(caplog, monkeypatch) -> pytest.LogCaptureFixture:
    """The qcfem log lines (qcfem's logger does not propagate once the CLI set it up)."""
    monkeypatch.setattr(logging.getLogger("qcfem"), "propagate", True)
    caplog.set_level(logging.INFO, logger="qcfem")
    return caplog


def test_log_lines_carry_the_label(log: pytest.LogCaptureFixture, monkeypatch) -> None:
    """Not on a terminal: "label: started", then every 2nd iteration prefixed by the label;
    without begin (``qcfem map``) the lines are as before."""
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    progress = Progress(total=5, enabled=True, every=2)
    for k in range(3):
        progress(record(k))
    progress.begin(FIRST)
    for k in range(3):
        progress(record(k))
    progress.begin(SECOND)
    progress(record(0))
    progress.close()
    progress(record(0, energy=None))  # no energy recorded: QC itself
    figures = "QC/E 2.500e-01 mu_max 0.2500 mu_mean 0.1250 folds 0"
    assert log.messages == [
        f"QC iteration 0: {figures}",
        "QC iteration 2: QC/E 8.333e-02 mu_max 0.2500 mu_mean 0.1250 folds 0",
        f"{FIRST}: started",
        f"{FIRST}: QC iteration 0: {figures}",
        f"{FIRST}: QC iteration 2: QC/E 8.333e-02 mu_max 0.2500 mu_mean 0.1250 folds 0",
        f"{SECOND}: started",
        f"{SECOND}: QC iteration 0: {figures}",
        f"{SECOND}: QC iteration 0: QC 5.000e-01 mu_max 0.2500 mu_mean 0.1250 folds 0",
    ]


def test_each_run_gets_a_bar_of_its_own(log: pytest.LogCaptureFixture, monkeypatch) -> None:
    """On a terminal: begin closes the bar and the next iteration starts one described by
    the label, counting from 0; no log lines."""
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    progress = Progress(total=4, enabled=True)
    progress.begin(FIRST)
    assert progress.bar is None  # no empty bar before the first iteration
    for k in range(3):
        progress(record(k))
    first = progress.bar
    assert first.desc == FIRST and first.n == 3
    progress.begin(SECOND)
    assert progress.bar is None and first.disable  # closed
    progress(record(0))
    assert progress.bar.desc == SECOND and progress.bar.n == 1
    progress.close()
    assert progress.bar is None
    progress.close()  # twice is harmless
    shown = terminal.getvalue()
    assert f"{FIRST}: " in shown and f"{SECOND}: " in shown and "3/4" in shown
    assert log.messages == []


def test_quiet_progress_says_nothing(log: pytest.LogCaptureFixture, monkeypatch) -> None:
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    progress = Progress(total=4, enabled=False)
    progress.begin(FIRST)
    progress(record(0))
    progress.close()
    assert log.messages == [] and sys.stderr.getvalue() == ""
