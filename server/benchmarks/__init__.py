"""Named benchmarks beside the first source's Table 1 (`hilbench bench NAME`): each measures whole processes
of the bench as a user runs them, as ratios side by side where a ratio is the figure."""
