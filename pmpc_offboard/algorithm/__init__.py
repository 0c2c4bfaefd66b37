"""The paper's algorithm, pure: numpy / torch / qpsolvers; no asyncio, sockets, files or clocks."""
