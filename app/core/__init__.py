"""Service core: settings, database sessions, security and problem+json errors."""
