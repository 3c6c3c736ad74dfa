"""Issue 18, "Tests that cannot fail": a broken product must fail the suite, not skip. Each case runs a test of
the suite in a child pytest with the product broken by a plugin (the CLI parser raises; the engine cannot be
imported), and checks that the test fails; and the fuzz count test, run on its own, generates its messages
instead of skipping."""
from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from tests.helpers import REPO


BREAKERS = {
    "broken_parser": '''
def pytest_configure(config):
    import actseg.client.cli.main as cli
    def build_parser():
        raise RuntimeError("a command module is broken")
    cli.build_parser = build_parser
''',
    "broken_engine": '''
def pytest_configure(config):
    import actseg.service.online as online
    del online.OnlineSegmenter           # `from actseg.service.online import OnlineSegmenter` raises ImportError
''',
}


def _outcome(tmp_path, test_id: str, plugin: str | None = None, timeout: float = 600) -> dict:
    """Run one test in a child pytest; {"tests", "failures", "errors", "skipped"} from its JUnit report."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    argv = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={tmp_path / 'r.xml'}",
            test_id]
    if plugin is not None:
        (tmp_path / f"{plugin}.py").write_text(BREAKERS[plugin])
        env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
        argv[3:3] = ["-p", plugin]
    proc = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    suite = ET.parse(tmp_path / "r.xml").getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    counts = {k: int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped")}
    counts["output"] = proc.stdout[-3000:]
    return counts


def test_a_broken_cli_parser_fails_the_deploy_contract_test(tmp_path):
    r = _outcome(tmp_path, "tests/deploy/test_deploy.py::"
                           "test_daemon_with_the_example_config_notifies_ready_serves_metrics_and_stops_on_sigterm",
                 "broken_parser")
    assert (r["tests"], r["skipped"], r["failures"] + r["errors"]) == (1, 0, 1), r["output"]
    assert "a command module is broken" in r["output"]


def test_a_broken_engine_import_fails_the_deploy_engine_test(tmp_path):
    r = _outcome(tmp_path, "tests/deploy/test_deploy.py::test_config_model_section_builds_the_engine", "broken_engine")
    assert (r["tests"], r["skipped"], r["failures"] + r["errors"]) == (1, 0, 1), r["output"]
    assert "ImportError" in r["output"]


@pytest.mark.timeout(900)
def test_the_fuzz_count_test_on_its_own_runs_instead_of_skipping(tmp_path):
    r = _outcome(tmp_path, "tests/service/daemon/test_reliability_fuzz.py::test_at_least_ten_thousand_messages_were_generated")
    assert (r["tests"], r["skipped"], r["failures"], r["errors"]) == (1, 0, 0, 0), r["output"]
