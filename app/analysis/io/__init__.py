"""Readers and writers of the session bundle format: one module per file format."""
