"""What runs mean, for people: reports, figures, the paper's reproduction and the
``zo-sim``/``zo-reproduce`` console scripts."""
