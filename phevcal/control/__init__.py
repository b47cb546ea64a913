"""Supervisory energy-management strategies (rule-based, ECMS, A-ECMS, DP, RL)."""
