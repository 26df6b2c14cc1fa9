"""The world: drifting fields, formation shapes, scenarios, and the reference simulator."""
