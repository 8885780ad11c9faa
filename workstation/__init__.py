"""The operator workstation: CLI, scenarios and (later) the viser web UI."""
