"""``teleprim console``: a person at the controls, the browser as the operator's station.

``runtime`` runs the slave and the agent in real time (ConsoleSession), ``workflow`` records
demos, learns and runs the user study, ``protocol`` checks the websocket's messages,
``server`` is the ASGI app (HTTP, websocket, security, the state broadcast) on uvicorn, and
``static/`` is the page. Nothing is imported here: the command line imports what it runs.
"""
