"""The model math of trackcosim: reference, plant, controller, observer, metrics.

Pure Python (``math`` and the standard library; python-control for the filter design);
nothing here imports an FMI library.  All imports inside the package are relative so the
FMU builder can bundle it under a unique package name.
"""
