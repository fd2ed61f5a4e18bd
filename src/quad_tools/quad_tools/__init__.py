"""Scenario runner, metrics, reports and plots of the quadrotor SMC suite."""
