"""The checkpoint journal (checkpoints.py) stays small under open/close churn: it is rewritten with every
checkpoint, so it remembers the open streams and only the latest closed ones."""
from __future__ import annotations

import json

from actseg.service.daemon.checkpoints import MAX_CLOSED_IN_JOURNAL, CheckpointStore


def test_the_journal_keeps_the_open_streams_and_only_the_latest_closes(tmp_path):
    store = CheckpointStore(tmp_path)
    state = {"stream": "x", "next_counter": 5}
    store.write("kept", {**state, "stream": "kept"})
    for k in range(MAX_CLOSED_IN_JOURNAL + 40):
        store.write(f"churn-{k}", {**state, "stream": f"churn-{k}"})
        store.remove(f"churn-{k}")
    store.flush()
    store.close()
    streams = json.loads((tmp_path / "checkpoints.journal").read_text())["streams"]
    assert streams["kept"]["closed"] is False
    closed = [name for name, entry in streams.items() if entry["closed"]]
    assert len(closed) == MAX_CLOSED_IN_JOURNAL and closed[-1] == f"churn-{MAX_CLOSED_IN_JOURNAL + 39}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoints.journal", "daemon.lock", "kept.ckpt.npz"]
