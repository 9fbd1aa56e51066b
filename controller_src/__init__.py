"""headneck controller_src."""
