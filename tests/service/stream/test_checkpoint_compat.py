"""Checkpoints written by an earlier actseg (commit 89b0b75, tests/data/checkpoints/make_checkpoints.py) restore:
each stream continues exactly as it did when those files were written (a daemon upgraded between a SIGTERM and
its restart loses nothing)."""
import numpy as np
import pytest

from actseg.service.daemon.checkpoints import CheckpointStore
from actseg.service.daemon.config import Limits
from actseg.service.stream.session import StreamSession
from tests.helpers import DATA as TEST_DATA

DATA = TEST_DATA / "checkpoints"
# stream, frames in the checkpoint, frames in all (make_checkpoints.STREAMS), dims
STREAMS = [("fixed", 150, 240, 3), ("selfcal", 420, 1020, 2)]


def _make_checkpoints():
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_checkpoints", DATA / "make_checkpoints.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("stream,n,total,dims", STREAMS)
def test_a_checkpoint_of_the_earlier_format_continues_the_stream(tmp_path, stream, n, total, dims):
    make = _make_checkpoints()
    (tmp_path / f"{stream}.ckpt.npz").write_bytes((DATA / f"{stream}.ckpt.npz").read_bytes())
    store = CheckpointStore(tmp_path)
    ((name, state),) = store.load_all()
    store.close()
    restored = StreamSession.from_state(state, Limits())
    assert name == stream and restored.dims == dims and restored.next_counter - restored.first_counter == n
    X = make.motion(total, dims, seed=len(stream))
    got = make.published(make.feed(restored, X, restored.first_counter, n, total) + restored.close())
    with np.load(DATA / "expected.npz", allow_pickle=False) as want:
        assert list(got["types"]) == list(want[f"{stream}.types"])
        # The expected numbers were written on another CPU: the compiled kernels' vector width and fused
        # multiply-adds change the last bits of a probability from one CPU to the next (never the messages, the
        # frames an event names, its revisions or its finality), so probabilities agree to 1e-9, not bit for bit.
        np.testing.assert_allclose(got["p"], want[f"{stream}.p"], rtol=0, atol=1e-9)
        events, want_events = got["events"], want[f"{stream}.events"]
        assert events.shape == want_events.shape
        np.testing.assert_array_equal(events[:, [0, 2, 3]], want_events[:, [0, 2, 3]])
        np.testing.assert_allclose(events[:, 1], want_events[:, 1], rtol=0, atol=1e-9)
