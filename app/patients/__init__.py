"""Patients: created by uploads, read by clinicians (own site) and researchers (pseudonymised)."""
