"""Live and recorded traces in the Rerun viewer (imported only when a viewer is asked for)."""
