"""Server-rendered HTML pages: the status page's view model and its inline SVG plots."""

from service.api.pages.svg import DriftSample, drift_plot
from service.api.pages.view import status_view

__all__ = ["DriftSample", "drift_plot", "status_view"]
