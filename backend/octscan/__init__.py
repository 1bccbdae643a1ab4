"""octscan: image-guided control of a flexible endoscopic robot for OCT path scanning.

The controller follows Zhang et al., "Image-Guided Control of an Endoscopic Robot for OCT Path
Scanning" (RA-L 2021); equation numbers in docstrings refer to that paper.
"""

__version__ = "0.1.0"
