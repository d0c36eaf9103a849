"""A run's recording (MCAP): its layout (topics, every descriptor's keys, raw-count scaling), the writer the
engine's document stream feeds, and the one reader. A leaf: it imports nothing of the engine, the drivers,
the service or the dashboard (an import-linter contract), so the dashboard reads recordings with the same
code as `station analyze`. See docs/recordings.md."""
