"""Private plumbing shared by the packages: validation (more to come with the restructuring)."""
