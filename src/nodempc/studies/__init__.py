"""Studies: runs of the whole pipeline under other params, as DVC experiments (``presets``: ablations and
preset studies; ``datasize``: the data-size study), and the model-based RL loop (``mbrl``). Each writes its
results under presets/results/ or metrics/; the report reads those files."""
