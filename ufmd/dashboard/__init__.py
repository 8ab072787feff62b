"""`ufmd dashboard`: a live operator page in the browser, served by a Zenoh client of the daemon
(command.py the command, bridge.py the session to the daemon, display.py what the plots draw,
operate.py the page's requests, server.py the web server, static/ the page with uPlot)."""
