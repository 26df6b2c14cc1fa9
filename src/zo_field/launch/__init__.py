"""``zo-launch``: the scenario's nodes as separate OS processes, watched and stopped."""
