import mi_hypertex  # selects the variant and registers the plugins
