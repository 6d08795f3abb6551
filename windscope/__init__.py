"""windscope: a warehouse and replay tool for multirotor wind research."""

import os

__version__ = "0.1.0"

#: The environment variable the jemalloc of deltalake and polars reads its options from (tikv-jemallocator's prefix).
JEMALLOC_CONF_VARIABLE = "_RJEM_MALLOC_CONF"
#: The options windscope gives it unless the environment already sets them: freed pages go back at once.
JEMALLOC_CONF = "dirty_decay_ms:0,muzzy_decay_ms:0"

# deltalake and polars allocate through their own jemalloc, which by default keeps freed pages resident for ten
# seconds (its dirty decay). An ingest writes a flight every two or three seconds, so the pages every flight's Delta
# writes freed piled up: 13-20 MB of the default campaign's peak RSS (issue 12 item 7). Returning them at once costs
# up to a tenth more CPU time (benchmarks/RESULTS.md). jemalloc reads this variable when each library loads its
# allocator, which is why it is set here, before any windscope module imports them; a value of the user's own is kept.
os.environ.setdefault(JEMALLOC_CONF_VARIABLE, JEMALLOC_CONF)
