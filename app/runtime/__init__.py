"""The flight application at run time: the loop body, mocap in, the vehicle link, supervision."""
