"""Real-time corrections about a nominal: linear MPC and neighboring optimal control (SPEC §6–7)."""
