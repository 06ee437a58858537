"""End-to-end tests of ``halfstep serve`` over real sockets."""
