"""actseg.client: rig publishers, subscribers, replay, file readers, bridges and the command line."""
