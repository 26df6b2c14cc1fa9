"""The world the agents move in: fields f_k, formation shapes, the scenario schema and the
range-sensor model. Pure numpy."""
