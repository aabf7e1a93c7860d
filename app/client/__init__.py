"""The acquisition PC's side: ``tremor upload`` (resumable tus upload of a bundle)."""
