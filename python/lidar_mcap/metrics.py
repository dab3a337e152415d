# metrics bindings arrive with the metrics module
