"""actseg.service.stream: one stream's pipeline without I/O, shared by the daemon and `actseg replay --local`.

    session.py           StreamSession: admission, block means, engine, events, sequence numbers, checkpoints
    event_policy.py      which boundary events a stream publishes (detector or threshold at lag)
    self_calibration.py  when a self-calibrating stream fits its priors, on which frames, and the fit itself
"""
