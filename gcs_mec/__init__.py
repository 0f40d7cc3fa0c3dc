"""MEC digital twin: agent and obstacle twins, detour planner, batch engine and the CLI."""
