"""actseg.protocol: the wire format (schema, validation, spec, golden vectors)."""
