"""Links between the controller and a robot: in-process simulation or UDP (PROTOCOL.md)."""
