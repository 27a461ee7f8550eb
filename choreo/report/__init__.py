"""Self-contained HTML pages (``choreo dance --report``, ``choreo evaluate --report``, ``choreo report``).

:mod:`choreo.report.html` builds a page from plain blocks (facts, tables, images, notes, a video);
:mod:`choreo.report.figures` draws the plots with matplotlib as PNG bytes. Images are inlined as
``data:`` URIs and the style sheet is inline: the page needs no network and no other file to be
read (a video too large to inline is the one exception: it is linked by a relative path). What goes
on each page is gathered above this folder (:mod:`choreo.dance.page`, :mod:`choreo.training.evaluation_page`).
"""
