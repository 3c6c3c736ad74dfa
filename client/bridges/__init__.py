"""Bridges between actseg and the streaming systems labs already run.

lsl: Lab Streaming Layer. `actseg bridge lsl --name NAME --to ENDPOINT` forwards an LSL outlet's samples to the
daemon (channel names from the stream's metadata, dt from its nominal rate, LSL timestamps mapped to this
machine's clock with the inlet's time correction); `--publish-lsl` pushes the daemon's boundary probabilities
and events back into LSL outlets, so LabRecorder stores them next to the capture. pylsl is an optional extra
(``pip install 'actseg[lsl]'``; its wheels bundle liblsl), imported only by the bridge.
"""
