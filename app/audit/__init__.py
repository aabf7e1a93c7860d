"""Audit log of every access to patient data, allowed or refused."""
