"""A call-order spy around a cell adapter, shared by the runner tests."""


class Spy:
    """Wraps an adapter and logs the order of calls."""

    def __init__(self, inner, fail_after_reads: int | None = None):
        self.inner = inner
        self.log: list[tuple] = []
        self.fail_after_reads = fail_after_reads
        self.reads = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def read(self):
        self.reads += 1
        if self.fail_after_reads is not None and self.reads > self.fail_after_reads:
            raise ConnectionError("link lost")
        m = self.inner.read()
        self.log.append(("read", m))
        return m

    def apply(self, cmd):
        self.log.append(("apply", cmd))
        self.inner.apply(cmd)

    def safe_state(self):
        self.log.append(("safe",))
        self.inner.safe_state()

    def wait_next(self):
        self.log.append(("wait",))
        self.inner.wait_next()
