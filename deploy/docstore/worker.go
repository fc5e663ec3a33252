package main

// The worker process: FerretDB with the SQLite backend on a Unix socket that
// only the supervising docstore process connects to. It is a separate process
// because a FerretDB 1.24 bug (a request that panics leaves an iterator
// unclosed, and its finalizer later panics) ends the whole process; the
// supervisor then starts a new worker while keeping the client port open.

import (
	"context"
	"fmt"
	"log/slog"
	"os"
	"os/signal"
	"syscall"
	"time"

	"github.com/FerretDB/FerretDB/ferretdb"
)

const (
	workerSocketEnv = "DOCSTORE_INTERNAL_WORKER_SOCKET"
	workerReadyLine = "docstore worker ready"
)

func runWorker(socket, dataDir string, level slog.Level) error {
	// The supervisor decides about Ctrl-C (it reaches the whole process group).
	signal.Ignore(syscall.SIGINT)

	logger := slog.New(slog.NewTextHandler(os.Stderr, &slog.HandlerOptions{Level: level}))
	fdb, err := ferretdb.New(&ferretdb.Config{
		Listener:  ferretdb.ListenerConfig{Unix: socket},
		Logger:    logger,
		Handler:   "sqlite",
		SQLiteURL: sqliteURL(dataDir),
	})
	if err != nil {
		return fmt.Errorf("cannot start FerretDB with data directory %q: %s", dataDir, cleanError(err))
	}

	ctx, stop := signal.NotifyContext(context.Background(), syscall.SIGTERM)
	defer stop()

	done := make(chan error, 1)
	go func() { done <- fdb.Run(ctx) }()
	go newIDIndexer(dataDir, logger).run(ctx)
	fmt.Fprintln(os.Stdout, workerReadyLine)

	select {
	case err := <-done:
		if err != nil {
			return fmt.Errorf("FerretDB stopped: %s", cleanError(err))
		}
		return nil
	case <-ctx.Done():
	}
	select {
	case err := <-done:
		if err != nil {
			return fmt.Errorf("FerretDB shutdown: %s", cleanError(err))
		}
		return nil
	case <-time.After(workerStopTimeout):
		return fmt.Errorf("FerretDB did not stop within %s", workerStopTimeout)
	}
}
