"""Rigs more than one test folder needs: each is a real thing, not a mock.

- ``core_server``: the real core behind a real socket, in a thread (for the
  clients in ``client/`` and the ``send`` and ``shell`` commands in ``cli/``);
- ``line_client``: a blocking line client;
- ``serve_process``: ``halfstep serve`` as a subprocess, its log read as it comes.
"""
