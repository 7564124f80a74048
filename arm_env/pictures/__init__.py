"""Pictures: arms on their maps (render) and charts (matplotlib, the [train] extra)."""
