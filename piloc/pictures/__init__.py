"""Pictures: frames and GIFs of episodes, map sheets, training curves and the experiments' charts.

* :mod:`piloc.pictures.render`: one environment's frame, GIF and PNG files.
* :mod:`piloc.pictures.maps`: map sheets.
* :mod:`piloc.pictures.curves`: a run's training curve.
"""
