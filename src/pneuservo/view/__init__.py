"""``pneuservo view``: a browser view of a running loop and of finished logs.

Layers: ``view`` sits above :mod:`pneuservo.rt` (whose log writer sends the live feed,
:mod:`pneuservo.rt.feed`) and :mod:`pneuservo.sim` (the results it replays), below the
command line. Importing this package imports nothing heavy; the web server (Starlette,
uvicorn) is imported when it starts.

* :mod:`~pneuservo.view.signals` — the charts and the series both sources become;
* :mod:`~pneuservo.view.feed` — the live feed's receiving side, the sessions, Stop;
* :mod:`~pneuservo.view.replay` — finished logs (Parquet results, ``.arrows`` streams);
* :mod:`~pneuservo.view.server` — the web server; ``static/`` the page and its chart library (uPlot, MIT);
* the command is :mod:`pneuservo.cli.view`; the loop's lateness with a page attached is :mod:`pneuservo.bench.view`.

docs/view.md is the user's guide.
"""

#: HTTP port of the page, and the UDP port of the live feed (``[io.feed] port``, :class:`pneuservo.rt.config.FeedIo`)
DEFAULT_PORT = 47880
DEFAULT_FEED_PORT = 47801
