"""The dock in a browser: ``neurehab dock serve --http 127.0.0.1:PORT`` serves a read-only view of the store
(fleet, devices, sessions and their reports, patients and their progress) with aiohttp, in the same event
loop as the link server or alone. :mod:`~dock.station.web.app` (routes, exposure rules, serving),
:mod:`~dock.station.web.pages` (one function per page), :mod:`~dock.station.web.html` (escaping and the page
shell), :mod:`~dock.station.web.reports` (how its report pages are built: the command hands it
:mod:`dock.report.web_pages`, since the station imports no report)."""
