"""Shape recognition from thread time series (LSTM and baselines); not built yet (issue 5)."""
