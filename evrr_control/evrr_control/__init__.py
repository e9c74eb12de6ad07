"""EVRR-K knee model, design optimizer, jump controller, monitor/recorder, bag analysis and replay."""
