"""Daemon configuration (defaults < TOML < flags) and the JSON log format."""
import io
import json
import logging

import pytest

from actseg.service.daemon.config import ConfigError, DaemonConfig, ModelDefaults, load_config
from actseg.service.daemon.logs import JsonFormatter, setup_logging
from tests.helpers import REPO



def test_defaults_bind_loopback():
    cfg = load_config()
    assert cfg == DaemonConfig()
    for endpoint in (cfg.ingest, cfg.publish, cfg.control):
        assert endpoint.startswith("tcp://127.0.0.1:")
    assert cfg.metrics_bind == "127.0.0.1"


def test_deploy_example_config_loads_and_flags_override(tmp_path):
    cfg = load_config(REPO / "deploy" / "config" / "actseg.toml",
                      {"ingest": "tcp://127.0.0.1:7000", "metrics_port": 0, "state_dir": str(tmp_path), "publish": None})
    assert cfg.ingest == "tcp://127.0.0.1:7000" and cfg.metrics_port == 0 and cfg.state_dir == str(tmp_path)
    assert cfg.publish == "tcp://127.0.0.1:5556"          # None = not given on the command line
    assert cfg.model.hazard is None and cfg.model.analysis_fps == 30.0 and cfg.model.calibrate == "auto"
    assert cfg.model == ModelDefaults()                     # the shipped example is the built-in defaults
    assert cfg.limits.max_streams == 256 and cfg.checkpoint.every_frames == 600


@pytest.mark.parametrize("text,needle", [
    ("bogus = 1", "bogus"),
    ("[model]\norder = 'three'", "model.order"),
    ("[model]\nordr = 3", "model.ordr"),
    ("[nonsense]\na = 1", "nonsense"),
    ("[limits]\nmax_dims = 4096", "max_dims"),
    ("[model]\nlag = 2000", "lag"),
    ("ingest = 'http://x'", "ingest"),
    ("[log]\nlevel = 'loud'", "log.level"),
    ("ingest = ", "not valid TOML"),
])
def test_bad_configs_name_the_key(tmp_path, text, needle):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert needle in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError):
        load_config(tmp_path / "nope.toml")


def test_json_formatter_one_object_per_line_with_context():
    buf = io.StringIO()
    logger = logging.getLogger("actseg.test.json")
    handler = logging.StreamHandler(buf)
    handler.setFormatter(JsonFormatter())
    logger.addHandler(handler)
    logger.propagate = False
    try:
        logger.warning("refused frames", extra={"stream": "rig-1", "code": "DIMS_MISMATCH"})
        try:
            raise ValueError("boom\nsecond line")
        except ValueError:
            logger.exception("failed")
    finally:
        logger.removeHandler(handler)
    lines = buf.getvalue().splitlines()
    assert len(lines) == 2
    first, second = map(json.loads, lines)
    assert first["msg"] == "refused frames" and first["stream"] == "rig-1" and first["level"] == "warning"
    assert "ValueError: boom" in second["exc"]


def test_setup_logging_captures_warnings():
    import warnings
    buf = io.StringIO()
    root = logging.getLogger()
    saved = list(root.handlers), root.level
    try:
        setup_logging("info", buf)
        warnings.warn("numpy said something", RuntimeWarning)
    finally:
        logging.captureWarnings(False)
        root.handlers[:] = saved[0]
        root.setLevel(saved[1])
    records = [json.loads(line) for line in buf.getvalue().splitlines()]
    assert any("numpy said something" in r["msg"] for r in records)
