"""headneck orchestrator."""
