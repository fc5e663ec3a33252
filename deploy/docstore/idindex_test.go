package main

import (
	"context"
	"database/sql"
	"io"
	"log/slog"
	"path/filepath"
	"strings"
	"testing"
)

// A database laid out as FerretDB's SQLite backend does: its collections
// table and one table per collection with the document in _ferretdb_sjson
// (300 documents: with a handful SQLite rightly prefers a scan).
func fakeFerretDB(t *testing.T, dir string, tables ...string) *sql.DB {
	t.Helper()
	db, err := sql.Open("sqlite", "file:"+filepath.Join(dir, "coworkcell.sqlite"))
	if err != nil {
		t.Fatal(err)
	}
	t.Cleanup(func() { db.Close() })
	stmts := []string{`CREATE TABLE _ferretdb_collections (name TEXT, table_name TEXT, settings TEXT)`}
	for _, tb := range tables {
		stmts = append(stmts,
			`CREATE TABLE "`+tb+`" (_ferretdb_sjson TEXT)`,
			`INSERT INTO _ferretdb_collections VALUES ('`+tb+`', '`+tb+`', '{}')`,
			`WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n WHERE i < 300)
			 INSERT INTO "`+tb+`" SELECT json_object('_id', 'id' || i, 'x', i) FROM n`)
	}
	for _, q := range stmts {
		if _, err := db.Exec(q); err != nil {
			t.Fatal(q, err)
		}
	}
	return db
}

// queryPlan is SQLite's plan for FerretDB's lookup by _id, on a new
// connection (one that planned the query before may keep its old plan).
func queryPlan(t *testing.T, dir, table string) string {
	t.Helper()
	db, err := sql.Open("sqlite", "file:"+filepath.Join(dir, "coworkcell.sqlite"))
	if err != nil {
		t.Fatal(err)
	}
	defer db.Close()
	rows, err := db.Query(`EXPLAIN QUERY PLAN SELECT _ferretdb_sjson FROM "`+table+`" WHERE _ferretdb_sjson->'$._id' = ?`, `"a"`)
	if err != nil {
		t.Fatal(err)
	}
	defer rows.Close()
	var plan []string
	for rows.Next() {
		var id, parent, unused int
		var detail string
		if err := rows.Scan(&id, &parent, &unused, &detail); err != nil {
			t.Fatal(err)
		}
		plan = append(plan, detail)
	}
	return strings.Join(plan, "; ")
}

func TestIDLookupsUseTheAddedIndex(t *testing.T) {
	dir := t.TempDir()
	db := fakeFerretDB(t, dir, "plan_runs_1a2b", "task_results_3c4d")
	if plan := queryPlan(t, dir, "plan_runs_1a2b"); !strings.Contains(plan, "SCAN") {
		t.Fatalf("before indexing the lookup should scan, plan: %s", plan)
	}
	x := newIDIndexer(dir, slog.New(slog.NewTextHandler(io.Discard, nil)))
	defer x.close()
	if err := x.once(context.Background()); err != nil {
		t.Fatal(err)
	}
	for _, tb := range []string{"plan_runs_1a2b", "task_results_3c4d"} {
		if plan := queryPlan(t, dir, tb); !strings.Contains(plan, "USING INDEX "+idIndexPrefix+tb) {
			t.Errorf("%s: lookup by _id does not use the index, plan: %s", tb, plan)
		}
	}
	// A collection dropped and created again (same table name) is indexed again.
	if _, err := db.Exec(`DROP TABLE "plan_runs_1a2b"`); err != nil {
		t.Fatal(err)
	}
	if _, err := db.Exec(`CREATE TABLE "plan_runs_1a2b" AS SELECT * FROM "task_results_3c4d"`); err != nil {
		t.Fatal(err)
	}
	if err := x.once(context.Background()); err != nil {
		t.Fatal(err)
	}
	if plan := queryPlan(t, dir, "plan_runs_1a2b"); !strings.Contains(plan, "USING INDEX") {
		t.Errorf("re-created table not indexed again, plan: %s", plan)
	}
}

func TestIndexerWaitsForFerretDBToSetUpTheDatabase(t *testing.T) {
	dir := t.TempDir()
	db, err := sql.Open("sqlite", "file:"+filepath.Join(dir, "new.sqlite"))
	if err != nil {
		t.Fatal(err)
	}
	defer db.Close()
	if _, err := db.Exec(`CREATE TABLE other (x)`); err != nil {
		t.Fatal(err)
	}
	x := newIDIndexer(dir, slog.New(slog.NewTextHandler(io.Discard, nil)))
	defer x.close()
	if err := x.once(context.Background()); err != nil {
		t.Errorf("a database without FerretDB's collections table: %v", err)
	}
}
