"""The engine: runs a compiled plan against a bay's devices, owns interruption and cleanup, and emits one
document stream per run."""
