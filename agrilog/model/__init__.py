"""The background model: network, training, decision rule, persistence, scoring, export."""
