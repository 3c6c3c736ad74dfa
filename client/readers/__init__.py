"""Capture-file readers: ASF/AMC, BVH, C3D, CSV, NPZ -> Recording (angles in unwrapped radians).

    from actseg.client.readers import load_recording
    rec = load_recording("86_01.amc", channels="arms")     # skeleton 86.asf found beside it; 120 Hz
    rec.X, rec.dt, rec.channels
"""
from actseg.client.readers.angles import euler_to_axis_angle, unwrap_angles
from actseg.client.readers.bvh import write_bvh
from actseg.client.readers.channels import PRESETS, select_channel_indices, select_channels
from actseg.client.readers.csvfile import write_csv
from actseg.client.readers.load import CMU_FPS, load_recording
from actseg.client.readers.npzfile import write_npz
from actseg.client.readers.recording import Recording, RecordingError

__all__ = ["load_recording", "Recording", "RecordingError", "select_channels", "select_channel_indices",
           "PRESETS", "euler_to_axis_angle", "unwrap_angles", "write_bvh", "write_csv", "write_npz", "CMU_FPS"]
