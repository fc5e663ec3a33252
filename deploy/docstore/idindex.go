package main

// Lookups by _id that use an index.
//
// FerretDB 1.24's SQLite backend pushes a filter on _id down to SQL as
// `WHERE _ferretdb_sjson->'$._id' = ?`, but the unique index it creates for
// _id is on a differently written expression, which SQLite cannot match, so
// every find/update/delete by _id scans the whole table: 16 ms for one
// replace in a 500-document collection here, and growing with it. The worker
// therefore adds, on every collection table, an index on exactly the
// expression FerretDB queries (1.6 ms for the same replace). FerretDB does
// not know about these indexes (they are not listed to clients) and dropping
// a collection drops its table with them.

import (
	"context"
	"database/sql"
	"fmt"
	"log/slog"
	"path/filepath"
	"strings"
	"time"

	_ "modernc.org/sqlite" // the SQLite driver FerretDB itself uses
)

const (
	idIndexPrefix   = "hrc_id_"
	idIndexInterval = 2 * time.Second // new collections get their index within this
)

// idIndexer keeps an _id lookup index on every collection table of every
// database (one SQLite file each) in a data directory.
type idIndexer struct {
	dataDir string
	logger  *slog.Logger
	dbs     map[string]*sql.DB // by file
}

func newIDIndexer(dataDir string, logger *slog.Logger) *idIndexer {
	return &idIndexer{dataDir: dataDir, logger: logger, dbs: map[string]*sql.DB{}}
}

// run indexes now and then every idIndexInterval until ctx ends.
func (x *idIndexer) run(ctx context.Context) {
	defer x.close()
	t := time.NewTicker(idIndexInterval)
	defer t.Stop()
	for {
		if err := x.once(ctx); err != nil && ctx.Err() == nil {
			x.logger.Warn("cannot add _id lookup indexes; lookups by _id stay scans", slog.String("error", err.Error()))
		}
		select {
		case <-ctx.Done():
			return
		case <-t.C:
		}
	}
}

func (x *idIndexer) close() {
	for _, db := range x.dbs {
		db.Close()
	}
}

// once adds the missing indexes.
func (x *idIndexer) once(ctx context.Context) error {
	files, err := filepath.Glob(filepath.Join(x.dataDir, "*.sqlite"))
	if err != nil {
		return err
	}
	for _, file := range files {
		if err := x.indexFile(ctx, file); err != nil {
			return fmt.Errorf("%s: %w", filepath.Base(file), err)
		}
	}
	return nil
}

func (x *idIndexer) indexFile(ctx context.Context, file string) error {
	db, ok := x.dbs[file]
	if !ok {
		var err error
		// The busy timeout as FerretDB's: an index is created while FerretDB writes.
		db, err = sql.Open("sqlite", "file:"+file+"?_pragma=busy_timeout(10000)")
		if err != nil {
			return err
		}
		db.SetMaxOpenConns(1)
		x.dbs[file] = db
	}
	var exists int
	err := db.QueryRowContext(ctx,
		`SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = '_ferretdb_collections'`).Scan(&exists)
	if err != nil || exists == 0 {
		return err // a database FerretDB has not set up yet
	}
	// Tables without our index (a dropped and re-created collection gets its old
	// table name back, without the index).
	tables, err := firstColumn(ctx, db, `SELECT table_name FROM _ferretdb_collections WHERE table_name NOT IN
		(SELECT tbl_name FROM sqlite_master WHERE type = 'index' AND name = '`+idIndexPrefix+`' || tbl_name)`)
	if err != nil {
		return err
	}
	for _, t := range tables {
		q := fmt.Sprintf(`CREATE INDEX IF NOT EXISTS %s ON %s (_ferretdb_sjson->'$._id')`,
			quoteIdent(idIndexPrefix+t), quoteIdent(t))
		if _, err := db.ExecContext(ctx, q); err != nil && !strings.Contains(err.Error(), "no such table") {
			return err // (a table dropped meanwhile needs no index)
		}
	}
	return nil
}

// firstColumn returns the first column of a query's rows.
func firstColumn(ctx context.Context, db *sql.DB, query string) ([]string, error) {
	rows, err := db.QueryContext(ctx, query)
	if err != nil {
		return nil, err
	}
	defer rows.Close()
	var out []string
	for rows.Next() {
		var s string
		if err := rows.Scan(&s); err != nil {
			return nil, err
		}
		out = append(out, s)
	}
	return out, rows.Err()
}

func quoteIdent(s string) string { return `"` + strings.ReplaceAll(s, `"`, `""`) + `"` }
