"""Engines and units of work, on SQLite and PostgreSQL alike.

SQLite: every connection gets WAL, foreign keys, a busy timeout and ``synchronous=FULL``.
Write units of work begin with ``BEGIN IMMEDIATE``: a transaction that reads and then writes
would otherwise try to upgrade its lock and get SQLITE_BUSY at once, ignoring the busy timeout.
Reads begin deferred, so WAL readers never wait for the writer. PostgreSQL: plain read committed;
code that must serialise (activation, episode start) locks the rig's row.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from service.alerts.policy import AlertPolicy
from service.errors import InsufficientStorage, Unavailable
from service.storage.uow import UnitOfWork

#: Milliseconds a SQLite writer waits for the lock before giving up.
SQLITE_BUSY_TIMEOUT_MS = 30_000
_WRITE = "calwatch_write"

Clock = Callable[[], float]


def make_engine(url: str, *, echo: bool = False) -> Engine:
    """An engine for ``url`` with Calwatch's connection settings."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            u, echo=echo, connect_args={"timeout": SQLITE_BUSY_TIMEOUT_MS / 1000}
        )
        _sqlite_hooks(engine)
        return engine
    return create_engine(u, echo=echo, pool_pre_ping=True, pool_size=10, max_overflow=20)


def _sqlite_hooks(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # Hand transaction control to SQLAlchemy (the "begin" hook below) instead of pysqlite.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        cur.execute("PRAGMA synchronous=FULL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        mode = "IMMEDIATE" if conn.get_execution_options().get(_WRITE) else "DEFERRED"
        conn.exec_driver_sql(f"BEGIN {mode}")


class Database:
    """One database: its engine, read and write units of work, and a clock for timestamps.

    ``clock`` returns Unix seconds; every time the service stamps comes from it.
    """

    def __init__(
        self, url: str, *, clock: Clock, echo: bool = False, alerting: AlertPolicy | None = None
    ) -> None:
        self.url = url
        self.engine = make_engine(url, echo=echo)
        self.clock = clock
        #: the alert sinks and rules every unit of work records alerts with
        self.alerting = alerting or AlertPolicy()
        self._read = sessionmaker(bind=self.engine, expire_on_commit=False, autoflush=False)
        self._write_engine = self.engine.execution_options(**{_WRITE: True})
        self._write = sessionmaker(
            bind=self._write_engine,
            expire_on_commit=False,
            autoflush=False,
        )

    @property
    def dialect(self) -> str:
        return self.engine.dialect.name

    @contextmanager
    def write(self) -> Iterator[UnitOfWork]:
        """A unit of work that may write: commits once at the end, rolls back on any error.

        A database that cannot be reached (connection refused or lost) raises
        :class:`~service.errors.Unavailable` (503), not the driver's error.
        """
        with _unreachable_is_unavailable(self), self._write() as session, session.begin():
            yield UnitOfWork(session, clock=self.clock, alerting=self.alerting)

    @contextmanager
    def read(self) -> Iterator[UnitOfWork]:
        """A read-only unit of work (rolled back at the end); unreachable -> Unavailable."""
        with _unreachable_is_unavailable(self), self._read() as session:
            try:
                yield UnitOfWork(session, clock=self.clock, alerting=self.alerting)
            finally:
                session.rollback()

    @contextmanager
    def connection(self, *, write: bool) -> Iterator[Connection]:
        """A bare Core connection in one transaction, committed at the end when ``write`` (a
        write begins as a unit of work does), else rolled back; unreachable -> Unavailable.

        For the per-frame path of ingest, where an ORM session's set-up and bookkeeping cost
        more than the statements (measured: 1.0 ms against 0.4 ms of CPU a frame row).
        """
        with _unreachable_is_unavailable(self):
            if write:
                with self._write_engine.begin() as conn:
                    yield conn
            else:
                with self.engine.connect() as conn:
                    try:
                        yield conn
                    finally:
                        conn.rollback()

    def session(self, *, write: bool) -> Session:
        """A bare session for code that manages its own transaction (migrations, tests)."""
        return self._write() if write else self._read()

    def ping(self) -> None:
        """Raise if the database cannot be reached."""
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))

    def dispose(self) -> None:
        self.engine.dispose()


_SQLITE_FULL = 13
_PG_DISK_FULL = "53100"


def _disk_full(orig: BaseException | None) -> bool:
    """Whether a driver error says the database's disk is full (SQLITE_FULL, SQLSTATE 53100)."""
    if getattr(orig, "sqlstate", None) == _PG_DISK_FULL:
        return True
    code = getattr(orig, "sqlite_errorcode", None)
    return code == _SQLITE_FULL or "database or disk is full" in str(orig)


@contextmanager
def _unreachable_is_unavailable(db: Database) -> Iterator[None]:
    """Turn "the database server is not there" into 503 ``unavailable``, and "its disk is
    full" into 507 ``insufficient_storage``.

    PostgreSQL: connection refused, the server shut down or restarted (the pool pre-pings, so
    the next unit of work after it is back gets a fresh connection). SQLite: a lock held past
    the busy timeout. Constraint violations and programming errors pass through unchanged.
    """
    try:
        yield
    except (OperationalError, InterfaceError) as e:
        if _disk_full(e.orig):
            raise InsufficientStorage(
                f"the database's disk is full ({db.dialect}: {str(e.orig).splitlines()[0]}); "
                "free disk space where the database keeps its files, then retry: this request "
                "was not stored",
                details={"database": db.dialect},
            ) from e
        raise Unavailable(
            f"the database ({db.dialect}) is not answering ({type(e.orig).__name__}); "
            "retry shortly",
            details={"database": db.dialect},
        ) from e
    except DBAPIError as e:
        if e.connection_invalidated:
            raise Unavailable(
                f"the connection to the database ({db.dialect}) was lost; retry shortly",
                details={"database": db.dialect},
            ) from e
        raise
