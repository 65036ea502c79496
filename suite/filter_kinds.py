"""The classical filters the observer comparison runs beside the KKL observers (``suite.kalman``): their names in
params.yaml and their titles in the tables. Kept apart from the filters themselves (torch) so that reading a
profile imports no numerics."""

from __future__ import annotations

FILTERS = ("ekf", "ukf")
FILTER_TITLES = {"ekf": "extended Kalman filter", "ukf": "unscented Kalman filter"}
