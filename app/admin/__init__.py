"""Administration: sites, users and stations (admins only; no patient data)."""
