"""The daemon's warm-up compiles every kernel signature a stream's frames reach before READY: after it, frames as
the codec decodes them (read-only views of the message), through a stream's admit and the engine threads' lane
call or through run_finite (replay --local), add no compiled signature, so no first stream waits on numba; and
the warm-up itself loads from numba's cache instead of compiling at every start."""
import os
import subprocess
import sys

import numpy as np

from actseg.protocol import INGEST, decode
from actseg.protocol.codec import encode_frames
from actseg.service.daemon.config import Limits
from actseg.service.daemon.server import warm_up_kernels
from actseg.service.models import gauss_wishart_poly as gw
from actseg.service.online.lane import LaneBatch, LaneRegistry
from actseg.service.stream.session import StreamSession
from actseg.service.stream.settings import ResolvedSettings

KERNELS = (gw.gw_filter_lane, gw.gw_filter_block)     # (the kernels they call compile inside them)


def signatures() -> list[int]:
    return [len(k.signatures) for k in KERNELS]


def test_decoded_frames_reach_no_kernel_signature_the_warm_up_left_out():
    lanes = LaneRegistry()
    warm_up_kernels(lanes)
    warmed = signatures()
    assert min(warmed) >= 2      # writable and read-only frames
    settings = ResolvedSettings(dims=3, dt=1 / 120, order=3, noise_sd=0.05, coef_var=160.0, hazard=0.01, lag=4,
                                max_hypotheses=16, granularity="movements", decimation=1, calibrate=False)
    session = StreamSession("w", settings, Limits())
    X = np.cumsum(np.random.default_rng(3).normal(scale=0.01, size=(12, 3)), axis=0)
    for i in range(6):             # one frame a message, as a live rig sends: the engine gets the wire's view
        msg = decode(encode_frames("w", i, np.array([i / 120]), X[i:i + 1]), INGEST)
        assert not msg.x.flags.writeable
        out = session.admit(msg)
        assert not out.work.X.flags.writeable
        batch = LaneBatch(lanes)
        batch.add(session.seg, out.work.X)
        batch.prepare()
        batch.run()
        batch.finish()
        assert batch.results[0].shape == (1, 5) and np.isfinite(batch.results[0]).all()
        session.finish(out, batch.results[0])
    for i in range(6, 12):         # replay --local
        session.process(decode(encode_frames("w", i, np.array([i / 120]), X[i:i + 1]), INGEST))
    assert session.next_counter == 12 and session.finished == 12
    assert signatures() == warmed


WARM_UP_IN_A_FRESH_PROCESS = """
import numba
from numba.typed import typedlist
from actseg.service.daemon.server import warm_up_kernels
from actseg.service.online.lane import LaneRegistry
warm_up_kernels(LaneRegistry())
compiled = [name for name in dir(typedlist) if isinstance(getattr(typedlist, name), numba.core.registry.CPUDispatcher)
            and getattr(typedlist, name).signatures]
print(compiled)
"""


def test_the_warm_up_compiles_none_of_typed_lists_own_methods():
    # they are compiled for each item type in every process and never cached: the lane handles' List is built and
    # changed by the cached functions of kernels/lane_handles.py instead, so a start loads and does not compile
    out = subprocess.run([sys.executable, "-c", WARM_UP_IN_A_FRESH_PROCESS], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
