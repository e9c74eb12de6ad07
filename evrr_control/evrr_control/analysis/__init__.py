"""Bag analysis and replay: bag_reader (rosbags, crash-tolerant), jump_analysis (recompute
the joint quantities and the report from the raw motor state), plots (the four panels),
analyze_cli / replay_cli (the executables), synthetic (a scripted jump on the model's plant)."""
