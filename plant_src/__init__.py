"""headneck plant_src."""
