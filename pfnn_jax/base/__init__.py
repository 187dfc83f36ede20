"""The ground floor: the input-error type, atomic writes, host transfers, compile options,
small-batch dispatch and the batched ``cond``. Imports nothing else of the library."""
