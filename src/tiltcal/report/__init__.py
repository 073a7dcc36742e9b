"""Reports: text tables, the HTML report, figures, the projection difference of two cameras."""
