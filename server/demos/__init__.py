"""The source's worked examples (seeds/000, Figs. 1-8): reset walk and latch, theory against each method."""
