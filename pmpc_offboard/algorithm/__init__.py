"""The paper's algorithm, pure: numpy / torch / qpsolvers only; no asyncio, sockets, files or clocks."""
