"""The kernel: the paper's and the benchmark's rules as pure functions of numbers, arrays and
text; it imports nothing of aerialvla outside this folder."""
