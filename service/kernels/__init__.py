"""actseg.service.kernels: the compiled pieces that the observation models and the online filter share.

    recursion.py   the run-length recursion in log space (reweight, prune, the bounded-lag step)
    lane_jobs.py   the job table of one lane call: several streams' frames in one compiled call
    lane_handles.py  the typed List of a lane kernel's stream handles, built and changed by cached functions

They sit below both `models/` and `online/` so that a model's compiled kernel and the filter that drives it
depend on the same primitives without depending on each other."""
