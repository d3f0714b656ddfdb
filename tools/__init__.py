"""Operator tools around the controller: telemetry export, reports and figures from recordings."""
