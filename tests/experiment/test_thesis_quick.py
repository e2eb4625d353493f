"""``fourphase experiment thesis --quick`` end to end: the report, its figures, its marks.

This is the CI's run of the experiment (marker ``experiment``): two verification seeds and
short runs, so its figures are not the thesis's (the 20-seed run is
``bench/bench_experiment.py``).
"""

from __future__ import annotations

import re
import shutil
import time
from pathlib import Path

import pytest

from gateway.cli import main as fourphase
from replay.experiment.claims import CLAIMS
from replay.experiment.figures import FIGURES

pytestmark = pytest.mark.experiment


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float]:
    # (its wall time is a benchmark's: bench/bench_experiment.py --quick)
    out = tmp_path_factory.mktemp("thesis")
    t0 = time.monotonic()
    assert fourphase(["experiment", "thesis", "--quick", "--no-progress", "--out", str(out)]) == 0
    return out, time.monotonic() - t0


def test_the_report_is_written_as_markdown_with_every_figure_beside_it(
    report: tuple[Path, float],
) -> None:
    out = report[0]
    md = (out / "report.md").read_text()
    for name in FIGURES:
        png = out / "figures" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"(figures/{name})" in md


def test_the_html_report_carries_its_figures_inside_it(report: tuple[Path, float]) -> None:
    page = (report[0] / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(FIGURES)
    assert 'src="figures/' not in page


def test_every_observation_is_marked_as_a_calibration_input_or_a_result(
    report: tuple[Path, float],
) -> None:
    md = (report[0] / "report.md").read_text()
    table = md.split("## The thesis beside ours")[1].split("\n## ")[0]
    rows = [r for r in table.splitlines() if r.startswith("| ") and "---" not in r][1:]
    assert len(rows) == len(CLAIMS)
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split(" | ")]
        verdict, source, why = cells[4], cells[5], cells[6]
        assert verdict in ("holds", "mixed", "differs")
        assert source == "result" or source.startswith("calibration input (")
        assert verdict == "holds" or (why and why != "(no cause recorded)"), row


def test_the_report_quotes_the_thesis_on_what_its_walking_quality_counts(
    report: tuple[Path, float],
) -> None:
    md = (report[0] / "report.md").read_text()
    assert "represents a phase delay in the plot" in md
    assert "sampled at φ = 0.05" in md and "per tick" in md


def test_the_report_lists_a_digest_for_every_run(report: tuple[Path, float]) -> None:
    md = (report[0] / "report.md").read_text()
    m = re.search(r" (\d+) runs on ", md)
    assert m is not None
    runs = md.split("## Every run and its digest")[1]
    digests = re.findall(r"`([0-9a-f]{16})`", runs)
    # (two runs may walk alike: 150 quick learning steps never reach the first refinement)
    assert len(digests) == int(m.group(1)) >= 40


def test_the_same_quick_run_gives_the_same_report_digest(
    report: tuple[Path, float], tmp_path: Path
) -> None:
    again = tmp_path / "again"
    assert fourphase(["experiment", "thesis", "--quick", "--no-progress", "--workers", "1",
                      "--out", str(again)]) == 0
    first = (report[0] / "report.md").read_text()
    second = (again / "report.md").read_text()

    def digest(md: str) -> str:
        m = re.search(r"Digest of all runs: `([0-9a-f]+)`", md)
        assert m is not None
        return m.group(1)

    assert digest(first) == digest(second)
    for name in FIGURES:  # the figures depend on the outcomes alone
        assert (report[0] / "figures" / name).read_bytes() == (again / "figures" /
                                                               name).read_bytes(), name


def test_a_stopped_experiment_goes_on_from_its_kept_runs_to_the_same_report(
    report: tuple[Path, float], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    kept = sorted((report[0] / "runs").glob("*.json"))
    assert len(kept) >= 40  # every run was kept as it finished
    again = tmp_path / "again"
    (again / "runs").mkdir(parents=True)
    for p in kept[3:]:  # as if stopped three runs before the end
        shutil.copy(p, again / "runs" / p.name)
    capsys.readouterr()
    assert fourphase(["experiment", "thesis", "--quick", "--no-progress", "--workers", "1",
                      "--out", str(again)]) == 0
    out = capsys.readouterr().out
    assert f"{len(kept) - 3} of them kept from before" in out, out
    first, second = (report[0] / "report.md").read_text(), (again / "report.md").read_text()
    assert re.findall(r"Digest of all runs: `[0-9a-f]+`", first) == re.findall(
        r"Digest of all runs: `[0-9a-f]+`", second)
    for name in FIGURES:
        assert (report[0] / "figures" / name).read_bytes() == (again / "figures" /
                                                               name).read_bytes(), name
    assert len(list((again / "runs").glob("*.json"))) == len(kept)
